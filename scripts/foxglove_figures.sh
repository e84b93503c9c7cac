#!/bin/bash
# The Foxglove figures of docs/measurements.md: `ispace demo --foxglove` at its real rate,
# the server's CPU over $1 seconds (default 30) with no viewer and then with one viewer
# subscribed to every channel (images included), and that viewer's message rates. Run from
# the repository root after `cargo build --release`; needs `pip install websocket-client`.
set -u
SECONDS_EACH=${1:-30}
B=${ISPACE:-target/release/ispace}
D=$(mktemp -d); HTTP=18300; WS=18301
$B demo --bind 127.0.0.1:$HTTP --foxglove 127.0.0.1:$WS > $D/demo.log 2>&1 &
DEMO=$!
sleep 8   # rendering the first loop, training
cpu() { awk '{print $14 + $15}' /proc/$DEMO/stat; }
TICK=$(getconf CLK_TCK)
A=$(cpu); sleep $SECONDS_EACH; Z=$(cpu)
echo "no viewer: $(echo "scale=3; ($Z - $A) / $TICK / $SECONDS_EACH" | bc) cores"
python3 - $WS $SECONDS_EACH $D/rates.txt <<'PY' &
import json, sys, time, collections, websocket
port, seconds, out = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
ws = websocket.create_connection(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])
topics, counts, sizes = {}, collections.Counter(), collections.Counter()
start = time.time(); subscribed = False
while time.time() - start < seconds + 2:
    message = ws.recv()
    if isinstance(message, str):
        m = json.loads(message)
        if m.get("op") == "advertise":
            for c in m["channels"]:
                topics[c["id"]] = c["topic"]
            subs = [{"id": i, "channelId": c} for i, c in enumerate(topics)]
            ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            subscribed = time.time()
        continue
    sub = int.from_bytes(message[1:5], "little")
    counts[sub] += 1; sizes[sub] += len(message)
elapsed = time.time() - subscribed
ids = list(topics)
with open(out, "w") as f:
    for i, c in enumerate(ids):
        f.write(f"{topics[c]}: {counts[i] / elapsed:.1f} msg/s, {sizes[i] / elapsed / 1e3:.1f} kB/s\n")
PY
VIEWER=$!
sleep 3
A=$(cpu); sleep $SECONDS_EACH; Z=$(cpu)
echo "one viewer: $(echo "scale=3; ($Z - $A) / $TICK / $SECONDS_EACH" | bc) cores"
wait $VIEWER
sort $D/rates.txt
kill $DEMO; wait $DEMO 2>/dev/null
