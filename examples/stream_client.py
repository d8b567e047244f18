"""Teleoperate over the stream: 1000 target poses a second (a circle in front of the LWR) and 10 states a second back.

python examples/stream_client.py [ws://127.0.0.1:8080/api/stream] [TOKEN]
"""

import json
import math
import sys
import time

from websockets.sync.client import connect

url = sys.argv[1] if len(sys.argv) > 1 else "ws://127.0.0.1:8080/api/stream"
headers = {"Authorization": f"Bearer {sys.argv[2]}"} if len(sys.argv) > 2 else {}
with connect(url, additional_headers=headers) as ws:
    ws.send(json.dumps({"rate": 10}))  # state messages per second
    start = time.monotonic()
    for seq in range(2000):  # two seconds of a 1 kHz device
        a = 2 * math.pi * seq / 2000
        ws.send(
            json.dumps(
                {
                    "seq": seq,
                    "position": [0.4 + 0.1 * math.cos(a), 0.3, 0.4 + 0.1 * math.sin(a)],
                    "direction": [1.0, 0.0, 0.0],
                }
            )
        )
        time.sleep(max(0.0, start + (seq + 1) / 1000 - time.monotonic()))
        try:
            msg = json.loads(ws.recv(timeout=0))
        except TimeoutError:
            continue
        print(
            f"t={msg['t']:.2f} target #{msg['seq']} ee={msg['ee_position']}"
            if msg["type"] == "state"
            else f"refused: {msg['detail']}"
        )
