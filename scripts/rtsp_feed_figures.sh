#!/bin/bash
# The figures of docs/measurements.md "Camera streams": four RTSP streams (codec $2: h264 or
# mjpeg) of sequence $1 through `ispace feed` into a local release server, run from the
# repository root after `cargo build --release`; $3 frames per camera (default 110).
#   target/release/ispace fixture /tmp/two --scene two-robots --format jpg
#   scripts/rtsp_feed_figures.sh /tmp/two h264
set -u
SEQ=$1; CODEC=$2; FRAMES=${3:-110}
B=${ISPACE:-target/release/ispace}
D=$(mktemp -d); PORT=18200
$B serve --data $D/data --bind 127.0.0.1:$PORT > $D/serve.log 2>&1 &
SERVE=$!
sleep 1
$B cameras import $SEQ/cam*/sensor.yaml --out $D/cams.json > /dev/null 2>&1
curl -s -X PUT -H 'content-type: application/json' --data @$D/cams.json http://127.0.0.1:$PORT/api/v1/cameras > /dev/null
curl -s -X POST -H 'content-type: application/json' --data '{"frame_sets": 10}' http://127.0.0.1:$PORT/api/v1/background > /dev/null
/usr/bin/python3 server/tests/peers/rtsp_server.py $SEQ --preroll 3 --empty 10 > $D/rtsp.out 2> $D/rtsp.err &
RTSP=$!
sleep 1.5
P=$(head -1 $D/rtsp.out)
/usr/bin/time -f "feed: %e s wall, %U s user, %S s sys, %M KB" $B feed --server http://127.0.0.1:$PORT --frames $FRAMES \
  cam0=rtsp://127.0.0.1:$P/cam0/$CODEC cam1=rtsp://127.0.0.1:$P/cam1/$CODEC cam2=rtsp://127.0.0.1:$P/cam2/$CODEC cam3=rtsp://127.0.0.1:$P/cam3/$CODEC 2>&1 | tail -6
sleep 3
curl -s http://127.0.0.1:$PORT/api/v1/live > $D/live.json
python3 - $D/live.json <<'PY'
import json,sys
l=json.load(open(sys.argv[1]))
st=l["stats"]; sy=l["sync"]
print("received", st["received"], "located", st["located"], "hull_only", st["hull_only"], "skipped", st["skipped"], "arrival_hz %.2f" % st["arrival_hz"], "latency", st["latency_ms"], "refined", st["refined_fraction"])
print("spread", sy["spread_ms"])
for c,v in sorted(sy["cameras"].items()):
    print(c, "rx", v["received"], "late", v["late"], "missing", v["missing"], "hz %.2f" % v["arrival_hz"], "offset %.1f ms" % v["clock_offset_ms"], v["timestamps"])
PY
ps -o cputime=,etime= -p $RTSP | sed "s/^/rtsp server cpu, elapsed: /"; ps -o cputime=,etime= -p $SERVE | sed "s/^/ispace serve cpu, elapsed: /"
kill $RTSP $SERVE 2>/dev/null
wait 2>/dev/null
