# tb-demo live server: the viser page and the API on port 8080.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1

# pinocchio's wheels link OpenMP's runtime, which slim images lack
RUN apt-get update && apt-get install -y --no-install-recommends libgomp1 && rm -rf /var/lib/apt/lists/*

# a non-root user owns nothing but its home; the installed package is read-only for it
RUN useradd --create-home --uid 10001 tb
# the package installed as `pip install <repo>` installs it, from its wheel (assets/ inside, as tb_core/assets), so
# the image runs what users run; the sources are dropped after. The robots extra for `--robot panda` etc.
COPY pyproject.toml setup.py README.md /tmp/tb-demo/
COPY tb_core /tmp/tb-demo/tb_core
COPY app /tmp/tb-demo/app
COPY assets /tmp/tb-demo/assets
RUN python3 -m venv /opt/venv && /opt/venv/bin/pip install "/tmp/tb-demo[robots]" && rm -rf /tmp/tb-demo \
  && chmod -R a+rX /opt/venv
ENV PATH=/opt/venv/bin:$PATH

USER tb
WORKDIR /home/tb
# numba's compile cache in the user's home, warmed at build time as that user: the server starts on compiled
# kernels instead of compiling them (about a minute of CPU) on its first steps. numba uses a cache directory only
# if it can write to it (it tries), so a cache warmed by root and read-only for this user would be ignored.
ENV NUMBA_CACHE_DIR=/home/tb/numba-cache
RUN python -m tb_core.warmup
EXPOSE 8080
HEALTHCHECK --interval=15s --timeout=5s --start-period=30s --retries=3 \
  CMD ["python3", "-c", "import urllib.request, sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8080/api/health', timeout=4).status == 200 else 1)"]
CMD ["tb-demo", "serve", "--host", "0.0.0.0", "--port", "8080", "--scenario", "lwr-teleop"]
