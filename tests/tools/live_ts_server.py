#!/usr/bin/env python3
"""A live camera over HTTP for the end-to-end tests: serves MPEG-TS segments one
after another on a clock that runs whether anyone watches or not, as a camera
does. A client that connects gets the segment that is on air now (from its
start) and then the following ones in real time; after the last one the camera
is off air (404).

    live_ts_server.py PORT SEGMENT_SECONDS SEG0.ts [SEG1.ts ...]

Prints "ready" once it listens.
"""
import http.server
import socketserver
import sys
import time

port = int(sys.argv[1])
seg_s = float(sys.argv[2])
segments = [open(p, "rb").read() for p in sys.argv[3:]]
t0 = time.monotonic()
CHUNKS = 30


class Handler(http.server.BaseHTTPRequestHandler):
    def log_message(self, *args):
        pass

    def do_GET(self):
        k = int((time.monotonic() - t0) / seg_s)
        if k >= len(segments):
            self.send_error(404, "off air")
            return
        self.send_response(200)
        self.send_header("Content-Type", "video/mp2t")
        self.end_headers()
        try:
            while k < len(segments):
                data = segments[k]
                step = (len(data) + CHUNKS - 1) // CHUNKS
                for i in range(CHUNKS):
                    self.wfile.write(data[i * step:(i + 1) * step])
                    self.wfile.flush()
                    # Each chunk at its time on the camera's clock.
                    due = t0 + k * seg_s + (i + 1) * seg_s / CHUNKS
                    time.sleep(max(0.0, due - time.monotonic()))
                k += 1
        except (BrokenPipeError, ConnectionResetError):
            pass


class Server(socketserver.ThreadingMixIn, http.server.HTTPServer):
    daemon_threads = True
    allow_reuse_address = True


with Server(("127.0.0.1", port), Handler) as srv:
    print("ready", flush=True)
    srv.serve_forever()
