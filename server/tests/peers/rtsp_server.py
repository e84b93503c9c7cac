#!/usr/bin/env python3
"""A real RTSP server for the tests and the live figures: GStreamer's gst-rtsp-server
serving the cameras of an ASL sequence as live streams.

    python3 rtsp_server.py SEQUENCE [--rate HZ] [--preroll S] [--empty N] [--port P]

serves rtsp://127.0.0.1:PORT/<camera>/h264 (x264, one key frame a second) and
rtsp://127.0.0.1:PORT/<camera>/mjpeg (JPEG 4:2:0 at quality 90, RFC 2435), and prints the
port once it listens. One clock for all cameras, as cameras filming one room have: the
first client to connect sets T0 = then + PREROLL (printed as "T0 <unix seconds>"); every
stream cycles the sequence's first N frames (the empty room) before T0 and shows frame k at
T0 + k / RATE, whenever its client connected; after the last frame it holds that frame (the
robots have stopped) until the client leaves.
RTCP sender reports carry the server's wall clock (NTP), every half second (real cameras:
every 1-5 s).
"""
import argparse
import math
import os
import sys
import threading
import time

import gi

gi.require_version("Gst", "1.0")
gi.require_version("GstRtspServer", "1.0")
from gi.repository import GLib, Gst, GstRtspServer  # noqa: E402

Gst.init(None)
arguments = argparse.ArgumentParser()
arguments.add_argument("sequence")
arguments.add_argument("--rate", type=float, default=15.0)
arguments.add_argument("--preroll", type=float, default=2.0)
arguments.add_argument("--empty", type=int, default=1)
arguments.add_argument("--port", default="0")
args = arguments.parse_args()
root, rate, preroll, port = args.sequence, args.rate, args.preroll, args.port
T0 = None
t0_lock = threading.Lock()


def clock_start():
    global T0
    with t0_lock:
        if T0 is None:
            T0 = time.time() + preroll
            print("T0 %.6f" % T0, flush=True)
        return T0

ENCODERS = {
    "h264": "jpegdec ! videoconvert ! video/x-raw,format=I420 ! "
    "x264enc tune=zerolatency speed-preset=ultrafast key-int-max={gop} bframes=0 ! "
    "video/x-h264,profile=baseline ! rtph264pay name=pay0 pt=96 config-interval=-1",
    # RFC 2435 carries 4:2:0 and 4:2:2 JPEG only, as cameras make it: re-encoded.
    "mjpeg": "jpegdec ! videoconvert ! video/x-raw,format=I420 ! jpegenc quality=90 ! rtpjpegpay name=pay0 pt=26",
}


def frames_of(camera):
    folder = os.path.join(root, camera, "data")
    return [open(os.path.join(folder, n), "rb").read() for n in sorted(os.listdir(folder))]


class Factory(GstRtspServer.RTSPMediaFactory):
    def __init__(self, frames, codec):
        super().__init__()
        self.frames = frames
        self.codec = codec
        # Each client gets its own pipeline, started at the current frame.
        self.set_shared(False)

    def do_create_element(self, url):
        caps = "image/jpeg,framerate={}/1000".format(int(rate * 1000))
        launch = "( appsrc name=src is-live=true do-timestamp=true format=time caps={} ! {} )".format(
            caps, ENCODERS[self.codec].format(gop=max(1, int(round(rate))))
        )
        return Gst.parse_launch(launch)

    def do_configure(self, media):
        source = media.get_element().get_by_name_recurse_up("src")
        stopped = threading.Event()
        media.connect("unprepared", lambda *_: stopped.set())
        media.connect("prepared", self.fast_reports)
        threading.Thread(target=self.push, args=(source, stopped), daemon=True).start()

    @staticmethod
    def fast_reports(media):
        for i in range(media.n_streams()):
            session = media.get_stream(i).get_rtpsession()
            if session is not None:
                session.set_property("rtcp-min-interval", 500_000_000)

    def push(self, source, stopped):
        t0 = clock_start()
        k = math.ceil((time.time() - t0) * rate)
        started = False
        while not stopped.is_set():
            delay = t0 + k / rate - time.time()
            if delay > 0:
                time.sleep(delay)
            if k < 0:
                frame = k % max(1, min(args.empty, len(self.frames)))
            else:
                frame = min(k, len(self.frames) - 1)
            buffer = Gst.Buffer.new_wrapped(self.frames[frame])
            result = source.emit("push-buffer", buffer)
            if result == Gst.FlowReturn.FLUSHING and not started:
                # appsrc takes buffers once its pipeline runs; the stream's description
                # (DESCRIBE) waits for the first one.
                time.sleep(0.01)
                k = max(k + 1, math.ceil((time.time() - t0) * rate))
                continue
            if result != Gst.FlowReturn.OK:
                return
            started = True
            k += 1


server = GstRtspServer.RTSPServer()
server.set_address("127.0.0.1")
server.set_service(port)
mounts = server.get_mount_points()
for camera in sorted(os.listdir(root)):
    if os.path.isfile(os.path.join(root, camera, "sensor.yaml")) and os.path.isdir(os.path.join(root, camera, "data")):
        frames = frames_of(camera)
        for codec in ENCODERS:
            mounts.add_factory("/{}/{}".format(camera, codec), Factory(frames, codec))
server.attach(None)
print(server.get_bound_port(), flush=True)
GLib.MainLoop().run()
