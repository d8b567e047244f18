# tb-demo behind a load balancer: replicas of the image, each a whole server with its own visitors' sessions.
# Sessions live in one replica's memory, so a visitor must keep reaching the same replica: the Ingress pins each
# browser (and each API client that keeps cookies) to one pod with a cookie, the Service by client address for
# traffic that bypasses the Ingress. Sizes follow `python -m bench.capacity` (README, "Per-visitor sessions").
# Validated in CI with kubernetes-validate; replace tb-demo.example.org and the token before applying.
apiVersion: v1
kind: Secret
metadata:
  name: tb-demo-token
type: Opaque
stringData:
  token: change-me-to-a-long-random-string
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: tb-demo
  labels:
    app: tb-demo
spec:
  replicas: 2
  selector:
    matchLabels:
      app: tb-demo
  template:
    metadata:
      labels:
        app: tb-demo
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
      terminationGracePeriodSeconds: 10  # the server exits within 2 s of SIGTERM
      containers:
        - name: tb-demo
          image: tb-demo:latest
          args: ["tb-demo", "serve", "--host", "0.0.0.0", "--port", "8080", "--sessions", "per-visitor",
                 "--max-sessions", "2", "--allowed-host", "tb-demo.example.org", "--token", "$(TB_TOKEN)"]
          env:
            - name: TB_TOKEN
              valueFrom:
                secretKeyRef:
                  name: tb-demo-token
                  key: token
          ports:
            - name: http
              containerPort: 8080
          # two cores a replica for two seats: bench/capacity.py measured two teleoperated sessions at 0.2-0.3 %
          # overrun steps each on two cores, three at 1-1.3 % (README, "Capacity"); memory as measured by the same
          # bench on 2026-12-24: 808 MiB PSS with two lwr-teleop sessions open (445 idle, about 31 more a session)
          resources:
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              cpu: "2"
              memory: 3Gi
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              add: ["SYS_NICE"]  # real-time priority for the 1 kHz loops
          # /api/health answers without the token: 503 while a loop it answers for (the shared one, every seated
          # visitor's) is dead, being restarted, or has made no step for a second (stopped, wedged)
          readinessProbe:
            httpGet:
              path: /api/health
              port: http
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
          livenessProbe:
            httpGet:
              path: /api/health
              port: http
            initialDelaySeconds: 30
            periodSeconds: 15
            timeoutSeconds: 3
            # the supervisor restarts a dead loop within a second, a stopped or wedged one within about 4 s; a minute
            # down is a dead pod
            failureThreshold: 4
---
apiVersion: v1
kind: Service
metadata:
  name: tb-demo
spec:
  selector:
    app: tb-demo
  ports:
    - name: http
      port: 80
      targetPort: http
  sessionAffinity: ClientIP
  sessionAffinityConfig:
    clientIP:
      timeoutSeconds: 3600
---
apiVersion: networking.k8s.io/v1
kind: Ingress
metadata:
  name: tb-demo
  annotations:
    # ingress-nginx: one replica per browser for the life of its session (websocket included)
    nginx.ingress.kubernetes.io/affinity: cookie
    nginx.ingress.kubernetes.io/session-cookie-name: tb-demo-replica
    nginx.ingress.kubernetes.io/session-cookie-max-age: "3600"
    nginx.ingress.kubernetes.io/proxy-read-timeout: "3600"  # the page's websocket stays open
spec:
  ingressClassName: nginx
  rules:
    - host: tb-demo.example.org
      http:
        paths:
          - path: /
            pathType: Prefix
            backend:
              service:
                name: tb-demo
                port:
                  name: http
