"""The web page of ``econav view``, served from the relay's process on 127.0.0.1.

| path           | what                                                                  |
|----------------|-----------------------------------------------------------------------|
| /              | the page (``page.html``, self-contained: no script or style from elsewhere) |
| /world.json    | the drive's world (:mod:`econav.viewer.world`); 404 while there is none |
| /history.json  | the drive so far (:class:`econav.viewer.relay.History`)               |

The page opens the relay's Foxglove WebSocket (subprotocol ``foxglove.sdk.v1``), subscribes to
the JSON channels of status, pose, energy, navigation, loop and truth, and redraws at most 20
times a second: the terrain, the obstacles, the routes, the rover and its trail, energy so far,
the status and each stop with its reason.
"""

from __future__ import annotations

import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib.resources import files
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from econav.viewer.relay import Relay


def page_html(ws_url: str, robot: str) -> bytes:
    """The page, configured to open ``ws_url`` and show ``robot``."""
    text = files("econav.viewer").joinpath("page.html").read_text(encoding="utf-8")
    config = json.dumps({"ws": ws_url, "robot": robot})
    return text.replace("/*CONFIG*/null", config).encode()


class PageServer:
    """The page's HTTP server on ``host:port`` (0: any free port), in a thread of its own."""

    def __init__(self, relay: Relay, host: str = "127.0.0.1", port: int = 8766) -> None:
        page = page_html(f"ws://{host}:{relay.port}", relay.robot)

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                path = self.path.split("?", 1)[0]
                if path in ("/", "/index.html"):
                    self._send(200, "text/html; charset=utf-8", page)
                elif path == "/world.json":
                    w = relay.world
                    if w is None:
                        self._send(404, "application/json", b'{"error": "no world yet"}')
                    else:
                        self._send(200, "application/json", w.to_json().encode())
                elif path == "/history.json":
                    self._send(200, "application/json", relay.history_json().encode())
                else:
                    self._send(404, "text/plain", b"not found")

            def _send(self, code: int, kind: str, body: bytes) -> None:
                self.send_response(code)
                self.send_header("Content-Type", kind)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, format: str, *args: Any) -> None:
                pass

        self.httpd = ThreadingHTTPServer((host, port), Handler)
        self.httpd.daemon_threads = True
        self.port = int(self.httpd.server_address[1])
        self.url = f"http://{host}:{self.port}/"
        self._thread = threading.Thread(target=self.httpd.serve_forever, name="econav-view-http", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self._thread.join(timeout=2.0)
