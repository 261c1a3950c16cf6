"""Local web page for drawing crayon prompts on renders (stdlib ``http.server``; host only).

Endpoints:
  ``GET /``                       the drawing page (``index.html`` next to this file);
  ``GET /api/renders``            names of the loaded renders (JSON list);
  ``GET /api/render/<name>.png``  one render;
  ``POST /api/predict``           ``{"render": name, "image": PNG data URL of the drawing}`` ->
      the extracted prompt, the extraction report, the pose from ``policy`` and the pose's
      prompt re-drawn on the render (``redrawn_png``); a prompt that cannot be read gives
      HTTP 422 with ``{"error": message}``.

A policy is any ``Policy`` callable; the default lifts the extracted prompt with the render's
depth (``lift.pose_from_prompt``), which is what a trained model's answer replaces.
"""

from __future__ import annotations

import base64
import dataclasses
import json
import pathlib
import threading
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import unquote

import cv2
import jax
import numpy as np

from crayon_jax.prompts import draw, extract, lift
from crayon_jax.types import Camera, Pose, Prompt

_PAGE = pathlib.Path(__file__).with_name("index.html")


@dataclasses.dataclass(frozen=True)
class View:
    """One render offered by the page: rgb ``[H, W, 3]`` uint8, depth ``[H, W]``, Camera."""

    rgb: np.ndarray
    depth: np.ndarray
    camera: Camera


@dataclasses.dataclass(frozen=True)
class PolicyInput:
    """What a policy sees: the drawn image, the prompt read from it, and the view."""

    image: np.ndarray
    prompt: Prompt
    report: extract.ExtractionReport
    view: View


Policy = Callable[[PolicyInput], Pose]


def lift_policy(inp: PolicyInput) -> Pose:
    """Default policy: the extracted prompt lifted with observed depth (no model)."""
    pose, _, _ = lift.pose_from_prompt(inp.prompt, inp.view.depth, inp.view.camera)
    return pose


def _png_bytes(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def decode_data_url(url: str) -> np.ndarray:
    """PNG data URL -> ``[H, W, 3]`` uint8 RGB (alpha dropped)."""
    if "," not in url:
        raise extract.ImageFormatError("image is not a data URL")
    raw = base64.b64decode(url.split(",", 1)[1])
    img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise extract.ImageFormatError("image data is not a decodable PNG")
    if img.ndim == 2:
        return img
    if img.shape[-1] == 4:
        img = img[..., :3]
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _listify(tree):
    return jax.tree_util.tree_map(lambda x: np.asarray(x).tolist(), tree)


def predict(views: dict[str, View], body: dict, policy: Policy = lift_policy) -> dict:
    """The ``/api/predict`` computation (also usable without a server).

    Raises:
      KeyError: unknown render; extract.PromptExtractionError: unreadable prompt.
    """
    view = views[body["render"]]
    img = decode_data_url(body["image"])
    prompt, report = extract.extract_prompt(img, extract.ExtractConfig(
        image_size=view.rgb.shape[:2]))
    pose = policy(PolicyInput(img, prompt, report, view))
    back = jax.tree_util.tree_map(np.asarray, draw.prompt_from_pose(
        jax.tree_util.tree_map(np.asarray, pose), view.camera))
    level = report.level or "d"
    back = back.replace(valid=np.asarray(back.valid) & np.asarray(prompt.valid))
    redrawn = draw.draw_prompt(view.rgb, back, level)
    return dict(
        prompt={k: _listify(getattr(prompt, k)) for k in (
            "contact_px", "up_px", "forward_px", "move_px", "valid")},
        report=dict(level=report.level, contact_source=report.contact_source,
                    dot_pixels=report.dot_pixels,
                    strokes={k: dataclasses.asdict(v) for k, v in report.strokes.items()},
                    unknown_colors=[list(u) for u in report.unknown_colors],
                    notes=list(report.notes)),
        pose={k: _listify(getattr(pose, k)) for k in ("contact", "up", "forward", "move_dir")},
        reprojected={k: _listify(getattr(back, k)) for k in (
            "contact_px", "up_px", "forward_px", "move_px")},
        redrawn_png="data:image/png;base64," + base64.b64encode(_png_bytes(redrawn)).decode())


def make_server(views: dict[str, View], host: str = "127.0.0.1", port: int = 0,
                policy: Policy = lift_policy) -> ThreadingHTTPServer:
    """An HTTP server for the page (not started; call ``serve_forever`` or ``serve_in_thread``).

    Args:
      views: name -> View offered on the page.
      host, port: bind address; port 0 picks a free port (``server.server_address``).
      policy: maps the extracted prompt to a Pose (plug a trained model in here).
    """

    class Handler(BaseHTTPRequestHandler):
        def log_message(self, *args):  # keep test output quiet
            pass

        def _send(self, code: int, data: bytes, ctype: str) -> None:
            self.send_response(code)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(data)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(data)

        def _json(self, code: int, obj) -> None:
            self._send(code, json.dumps(obj).encode(), "application/json")

        def do_GET(self):  # noqa: N802 (http.server API)
            path = unquote(self.path.split("?", 1)[0])
            if path in ("/", "/index.html"):
                self._send(200, _PAGE.read_bytes(), "text/html; charset=utf-8")
            elif path == "/api/renders":
                self._json(200, list(views))
            elif path.startswith("/api/render/") and path.endswith(".png"):
                name = path[len("/api/render/"):-4]
                if name not in views:
                    self._json(404, {"error": f"no render {name!r}"})
                    return
                self._send(200, _png_bytes(views[name].rgb), "image/png")
            else:
                self._json(404, {"error": f"no such path {path}"})

        def do_POST(self):  # noqa: N802
            if self.path != "/api/predict":
                self._json(404, {"error": f"no such path {self.path}"})
                return
            try:
                n = int(self.headers.get("Content-Length", 0))
                body = json.loads(self.rfile.read(n))
                self._json(200, predict(views, body, policy))
            except extract.PromptExtractionError as e:
                self._json(422, {"error": f"{type(e).__name__}: {e}"})
            except KeyError as e:
                self._json(404, {"error": f"unknown render {e}"})
            except (ValueError, TypeError) as e:
                self._json(400, {"error": f"bad request: {e}"})

    return ThreadingHTTPServer((host, port), Handler)


def serve_in_thread(server: ThreadingHTTPServer) -> threading.Thread:
    """Starts ``server.serve_forever`` in a daemon thread; stop with ``server.shutdown()``."""
    t = threading.Thread(target=server.serve_forever, daemon=True)
    t.start()
    return t
