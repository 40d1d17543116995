#!/usr/bin/python3
"""A real RTSP server for the end-to-end tests (GStreamer's RTSP server).

Serves a live test picture (a ball moving over a dark background, MJPEG over RTP)
at rtsp://127.0.0.1:PORT/cam, like an IP camera, and prints "ready" once it
listens. With USER:PASSWORD it asks for them (HTTP basic authentication) and
refuses every other client. Usage: rtsp_server.py PORT [USER:PASSWORD]
"""

import sys

import gi

gi.require_version("Gst", "1.0")
gi.require_version("GstRtspServer", "1.0")
from gi.repository import GLib, Gst, GstRtspServer  # noqa: E402


def main() -> int:
    if len(sys.argv) not in (2, 3) or not sys.argv[1].isdigit():
        print("usage: rtsp_server.py PORT [USER:PASSWORD]", file=sys.stderr)
        return 2
    Gst.init(None)
    server = GstRtspServer.RTSPServer()
    server.set_address("127.0.0.1")
    server.set_service(sys.argv[1])
    factory = GstRtspServer.RTSPMediaFactory()
    factory.set_launch(
        "( videotestsrc pattern=ball is-live=true "
        "! video/x-raw,width=320,height=240,framerate=30/1 ! videoconvert "
        "! video/x-raw,format=I420 "
        "! jpegenc quality=90 ! rtpjpegpay name=pay0 pt=26 )"
    )
    factory.set_shared(True)
    if len(sys.argv) == 3:
        user, _, password = sys.argv[2].partition(":")
        token = GstRtspServer.RTSPToken()
        token.set_string("media.factory.role", "viewer")
        auth = GstRtspServer.RTSPAuth()
        auth.add_basic(GstRtspServer.RTSPAuth.make_basic(user, password), token)
        server.set_auth(auth)
        permissions = GstRtspServer.RTSPPermissions()
        permissions.add_role_from_structure(
            Gst.Structure.new_from_string(
                "viewer, media.factory.access=(boolean)true, "
                "media.factory.construct=(boolean)true"
            )
        )
        factory.set_permissions(permissions)
    server.get_mount_points().add_factory("/cam", factory)
    if server.attach(None) == 0:
        print(f"cannot listen on 127.0.0.1:{sys.argv[1]}", file=sys.stderr)
        return 1
    print("ready", flush=True)
    GLib.MainLoop().run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
