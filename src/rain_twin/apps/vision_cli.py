"""``rain-twin robots ...`` and ``rain-twin visual-server ...``: the visual server's buttons (§5.3).

* ``robots list|add|modify|remove --db PATH`` -- the robot database GUI of Fig. 5.7.
  ``add`` stores the id's generated SIFT marker views (``vision.markers.marker_views``)
  unless marker PNGs are given with ``--marker FILE ... --orientations DEG,...``.
* ``visual-server (--video FILE | --images DIR) --calibration YAML --db PATH`` -- Start
  Streaming on recorded frames: the same recogniser and :class:`VisualServer` the
  simulator uses, in lock-step on the frames' timestamps (``--threaded`` runs the real
  two threads instead). The localisations are printed (decoded fields + hex) and/or sent
  as UDP datagrams (``--send udp://127.0.0.1:PORT``). Goals (Set Goal) can be typed in
  pixels or cm, or taken from a photo of the robots placed at their goals.

``cli.py`` wires these in with :func:`add_vision_commands`; :func:`main` runs them alone.
Errors a user can cause raise :class:`UserError` (one line, exit 2).
"""

from __future__ import annotations

import argparse
import math
import socket
import sys
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np

from rain_twin.apps.cliargs import HintingParser, number, run_command
from rain_twin.core.errors import UserError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm")


# --- argument types ------------------------------------------------------------------------
def _robot_id(text: str) -> int:
    from rain_twin.vision.robot_db import MAX_DB_ROBOT_ID, MIN_ROBOT_ID

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer robot id, got {text!r}") from None
    if not MIN_ROBOT_ID <= value <= MAX_DB_ROBOT_ID:
        raise argparse.ArgumentTypeError(f"robot id {value} outside {MIN_ROBOT_ID}..{MAX_DB_ROBOT_ID}")
    return value


_non_negative_float = number(non_negative=True)
_positive_float = number(positive=True)


def _goal(text: str) -> tuple[int, float, float, float]:
    """``ID,X,Y[,DEG]``."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) not in (3, 4):
        raise argparse.ArgumentTypeError(f"expected ID,X,Y or ID,X,Y,DEG, got {text!r}")
    try:
        rid = int(parts[0])
        x, y = float(parts[1]), float(parts[2])
        deg = float(parts[3]) if len(parts) == 4 else 0.0
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected ID,X,Y[,DEG] numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in (x, y, deg)):
        raise argparse.ArgumentTypeError(f"expected finite numbers, got {text!r}")
    return rid, x, y, deg


def check_reachable(url: str, target: tuple[str, int]) -> None:
    """Refuse a ``--send`` target the OS has no route to (or forbids: a broadcast address), before any
    frame is read: ``connect()`` on a UDP socket checks the route and sends nothing (POSIX connect(2))."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect(target)
    except OSError as exc:
        raise UserError(f"--send {url}: cannot send to {target[0]}:{target[1]} "
                        f"({exc.strerror or exc})") from None
    finally:
        probe.close()


def parse_udp_target(url: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` -> (host, port); HOST an IPv4 literal or ``localhost``."""
    import ipaddress

    parts = urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        port = None
    host = parts.hostname
    if parts.scheme != "udp" or not host or port is None or port == 0 or parts.path not in ("", "/"):
        raise UserError(f"--send {url}: expected udp://HOST:PORT, e.g. udp://127.0.0.1:1010")
    if host != "localhost":
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise UserError(f"--send {url}: host {host!r} is not an IPv4 address or localhost") from None
    return host, port


# --- robots ---------------------------------------------------------------------------------
def _read_markers(files: list[Path], orientations: str | None) -> list[tuple[float, np.ndarray]]:
    import cv2

    from rain_twin.vision.images import MAX_MARKER_PIXELS, read_image_file
    from rain_twin.vision.recognizer import MIN_INLIERS, MIN_MARKER_FEATURES, sift_feature_count

    if orientations is None:
        raise UserError("--marker needs --orientations DEG,DEG,... (one angle per marker file)")
    try:
        angles = [float(a) for a in orientations.split(",")]
    except ValueError:
        raise UserError(f"--orientations {orientations[:80]!r}: expected comma-separated degrees") from None
    bad = [a for a in angles if not (math.isfinite(a) and 0.0 <= a < 360.0)]
    if bad:
        raise UserError(f"--orientations: {bad[0]:g} deg: expected each angle in [0, 360)")
    if len(angles) != len(files):
        raise UserError(f"--orientations gives {len(angles)} angles for {len(files)} --marker files")
    out = []
    for a, f in zip(angles, files):
        img = read_image_file(f, "--marker", MAX_MARKER_PIXELS, cv2.IMREAD_UNCHANGED)
        n = sift_feature_count(img)
        if n < MIN_MARKER_FEATURES:
            raise UserError(f"--marker {f}: {n} SIFT feature{'s' if n != 1 else ''}; expected at least "
                            f"{MIN_MARKER_FEATURES} (the recogniser needs {MIN_INLIERS} matched inliers to "
                            f"recognise a marker): use a textured marker image")
        out.append((a, img))
    return out


def _markers_for(args: argparse.Namespace) -> list[tuple[float, np.ndarray]] | None:
    if args.marker:
        return _read_markers(args.marker, args.orientations)
    if args.orientations is not None:
        raise UserError("--orientations needs --marker files")
    return None


def cmd_robots_list(args: argparse.Namespace) -> int:
    from rain_twin.vision.robot_db import RobotDB

    with RobotDB(args.db, create=False) as db:
        rows = db.robots()
    if not rows:
        print(f"{args.db}: no robots")
        return 0
    print(f"{'id':>3}  {'ip':<15}  markers")
    for r in rows:
        print(f"{r.robot_id:>3}  {r.ip:<15}  {r.n_markers}")
    return 0


def cmd_robots_add(args: argparse.Namespace) -> int:
    from rain_twin.vision.robot_db import RobotDB

    markers = _markers_for(args)
    source = "marker files"
    if markers is None:
        from rain_twin.vision.markers import marker_views

        markers = marker_views(args.id)
        source = "generated SIFT marker views"
    with RobotDB(args.db) as db:
        db.add_robot(args.id, args.ip, markers)
    print(f"{args.db}: added robot {args.id} ({args.ip}) with {len(markers)} {source}")
    return 0


def cmd_robots_modify(args: argparse.Namespace) -> int:
    from rain_twin.vision.robot_db import RobotDB

    markers = _markers_for(args)
    if markers is None and args.regenerate:
        from rain_twin.vision.markers import marker_views

        markers = marker_views(args.id)
    if args.ip is None and markers is None:
        raise UserError("robots modify: nothing to change (give --ip, --marker files or --regenerate)")
    with RobotDB(args.db, create=False) as db:
        db.update_robot(args.id, ip=args.ip, markers=markers)
    print(f"{args.db}: modified robot {args.id}")
    return 0


def cmd_robots_remove(args: argparse.Namespace) -> int:
    from rain_twin.vision.robot_db import RobotDB

    with RobotDB(args.db, create=False) as db:
        db.remove_robot(args.id)
    print(f"{args.db}: removed robot {args.id}")
    return 0


# --- visual server ----------------------------------------------------------------------------
def _video_frames(path: Path, fps_arg: float | None) -> tuple[Iterator[np.ndarray], float, np.ndarray]:
    import cv2

    from rain_twin.vision.images import MAX_FRAME_PIXELS, check_declared, declared_size

    if path.is_dir():
        raise UserError(f"--video {path}: is a folder, expected a video file (--images reads a folder of frames)")
    if not path.is_file():
        raise UserError(f"--video {path}: no such file")
    try:
        with open(path, "rb") as f:
            head = f.read(65536)
    except OSError as exc:
        raise UserError(f"--video {path}: cannot read it ({exc.strerror or exc})") from None
    if declared_size(head) is not None:     # an image file: FFmpeg would decode it whole just to open it
        check_declared(head, f"--video {path}", MAX_FRAME_PIXELS)
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise UserError(f"--video {path}: OpenCV cannot open it as a video")
    w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0)
    if w * h > MAX_FRAME_PIXELS:        # the container's frame size, before a frame is decoded
        cap.release()
        raise UserError(f"--video {path}: frames of {w}x{h} px = {w * h / 1e6:.1f} megapixels, more than the "
                        f"{MAX_FRAME_PIXELS / 1e6:.1f} megapixels allowed")
    ok, first = cap.read()
    if not ok or first is None:
        cap.release()
        raise UserError(f"--video {path}: no frame could be read")
    fps = fps_arg or float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    if not (fps > 0 and math.isfinite(fps)):
        cap.release()
        raise UserError(f"--video {path}: the file gives no frame rate; pass --fps")

    def gen() -> Iterator[np.ndarray]:
        try:
            img = first
            while True:
                yield cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
                ok, img = cap.read()
                if not ok:
                    return
        finally:
            cap.release()

    return gen(), fps, cv2.cvtColor(first, cv2.COLOR_BGR2RGB)


def _read_image(path: Path, what: str) -> np.ndarray:
    import cv2

    from rain_twin.vision.images import MAX_FRAME_PIXELS, read_image_file

    return cv2.cvtColor(read_image_file(path, what, MAX_FRAME_PIXELS), cv2.COLOR_BGR2RGB)


def _folder_frames(folder: Path, fps: float) -> tuple[Iterator[np.ndarray], float, np.ndarray]:
    if not folder.is_dir():
        raise UserError(f"--images {folder}: no such folder")
    try:
        files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and not p.is_dir())
    except OSError as exc:
        raise UserError(f"--images {folder}: cannot list the folder ({exc.strerror or exc})") from None
    if not files:
        raise UserError(f"--images {folder}: no image files ({', '.join(IMAGE_SUFFIXES)})")
    first = _read_image(files[0], "--images")

    def gen() -> Iterator[np.ndarray]:
        yield first
        for f in files[1:]:
            img = _read_image(f, "--images")
            if img.shape[:2] != first.shape[:2]:     # the calibration is checked against the first frame
                raise UserError(f"--images {f}: {img.shape[1]}x{img.shape[0]} px, but the first frame "
                                f"({files[0].name}) is {first.shape[1]}x{first.shape[0]} px")
            yield img

    return gen(), fps, first


def _load_calibration(path: Path):
    import cv2

    from rain_twin.vision.calibration import Calibration

    try:
        return Calibration.load(path)
    except (cv2.error, SystemError) as exc:
        # a file FileStorage cannot parse raises cv2.error, surfaced as SystemError by the binding
        cause = exc.__cause__ if isinstance(exc, SystemError) and exc.__cause__ is not None else exc
        text = str(cause).strip()
        msg = text.split("error: ", 1)[-1].splitlines()[0] if text else type(cause).__name__
        raise UserError(f"--calibration {path}: not an OpenCV FileStorage YAML calibration ({msg})") from None


def _sift_recognizer(markers_by_id, calibration):
    from rain_twin.vision.recognizer import SiftRecognizer

    return SiftRecognizer(markers_by_id, calibration)


def format_emitted(em) -> str:
    """One printed line: simulated time, decoded fields with their units (floor-plane pixels and
    degrees, the firmware frame of protocol.Localization), and the 12 bytes in hex."""
    loc = em.localization()
    return (f"t={em.t_s:9.3f} s  id={loc.robot_id} {loc.mt.name:<12} sx={loc.sx:>3} px sy={loc.sy:>3} px "
            f"or={loc.orientation:>3} deg cx={loc.cx:>3} px cy={loc.cy:>3} px  {em.datagram.hex(' ')}")


def run_visual_server(args: argparse.Namespace,
                      recognizer_factory: Callable = _sift_recognizer, out=None) -> int:
    """The ``visual-server`` command; ``recognizer_factory(markers_by_id, calibration)`` builds the recogniser."""
    from rain_twin.vision.robot_db import RobotDB
    from rain_twin.vision.server import VisualServer

    out = out or sys.stdout
    do_print = args.print or args.send is None
    target = parse_udp_target(args.send) if args.send is not None else None
    if target is not None:
        check_reachable(args.send, target)
    if args.video is not None:
        frames, fps, first = _video_frames(args.video, args.fps)
    else:
        frames, fps, first = _folder_frames(args.images, args.fps or 10.0)
    calibration = _load_calibration(args.calibration)
    size = getattr(calibration, "image_size", (0, 0))
    if size[0] and size[1] and (first.shape[1], first.shape[0]) != tuple(size):
        raise UserError(f"--calibration {args.calibration}: calibrated for {size[0]}x{size[1]} px, "
                        f"but the frames are {first.shape[1]}x{first.shape[0]} px")
    with RobotDB(args.db, create=False) as db:
        markers_by_id = db.markers_by_id()
    goal_photo = _read_image(args.goals_from_image, "--goals-from-image") if args.goals_from_image else None

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM) if target else None
    counts: Counter[tuple[int, str]] = Counter()
    unsent = [0]

    def send(datagram: bytes) -> None:
        # UDP is unreliable as the lab's radio was: a datagram the OS will not send (the ICMP refusal
        # of an earlier one, a route gone, ENOBUFS) is lost, counted and warned about once, not fatal
        if sock is not None:
            try:
                sock.sendto(datagram, target)
            except OSError as exc:
                unsent[0] += 1
                if unsent[0] == 1:
                    print(f"rain-twin: warning: --send {args.send}: a datagram was not sent ({exc.strerror or exc}); "
                          f"going on, the failures are counted", file=sys.stderr)

    def on_emit(em) -> None:
        counts[(em.robot_id, em.localization().mt.name)] += 1
        if do_print:
            print(format_emitted(em), file=out, flush=args.threaded)

    try:
        server = VisualServer(recognizer_factory(markers_by_id, calibration), markers_by_id, send,
                              on_emit=on_emit, latency_s=args.latency)
        if goal_photo is not None:
            found = server.set_goals_from_image(goal_photo)
            missing = sorted(set(markers_by_id) - set(found))
            print(f"# goals from {args.goals_from_image}: robots {found}"
                  + (f"; not recognised: {missing}" if missing else ""), file=out)
        for rid, x, y, deg in args.goal_px:
            server.set_goal_px(rid, x, y, deg)
        for rid, x, y, deg in args.goal_cm:
            server.set_goal_cm(rid, x, y, deg)
        if args.threaded:
            server.start(frames)
            try:
                server.join(None)
            except KeyboardInterrupt:
                server.stop()
                server.join(10.0)
                raise
        else:
            server.drain(0.0)                      # typed goals go out before the first frame
            for k, frame in enumerate(frames):
                server.step(frame, k / fps)
    finally:
        if sock is not None:
            sock.close()
    per_robot = ", ".join(f"robot {r} {mt} x{n}" for (r, mt), n in sorted(counts.items())) or "none"
    print(f"# {server.frames_processed} frames recognised, {server.frames_skipped} skipped "
          f"(recogniser busy); datagrams: {per_robot}"
          + (f"; sent to udp://{target[0]}:{target[1]}" if target else "")
          + (f" ({unsent[0]} not sent)" if unsent[0] else ""), file=out)
    return 0


def cmd_visual_server(args: argparse.Namespace) -> int:
    return run_visual_server(args)


# --- wiring ------------------------------------------------------------------------------------
def add_vision_commands(subparsers: argparse._SubParsersAction) -> None:
    """Add ``robots`` and ``visual-server`` to the ``rain-twin`` sub-command parser."""
    from rain_twin.vision.server import RECOGNITION_LATENCY_S

    robots = subparsers.add_parser("robots", help="the visual server's robot database (thesis §5.3)")
    rsub = robots.add_subparsers(dest="robots_command", required=True)

    def db_arg(p: argparse.ArgumentParser) -> None:
        p.add_argument("--db", type=Path, required=True, help="robot database (SQLite file)")

    def marker_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("--marker", type=Path, action="append", default=[], metavar="PNG",
                       help="a marker image (repeat; default: the id's generated SIFT marker views)")
        p.add_argument("--orientations", default=None, metavar="DEG,DEG,...",
                       help="the orientation of each --marker image, in degrees")

    p = rsub.add_parser("list", help="list the robots")
    db_arg(p)
    p.set_defaults(func=cmd_robots_list)
    p = rsub.add_parser("add", help="add a robot (id, IP address, marker images)")
    db_arg(p)
    p.add_argument("--id", type=_robot_id, required=True, help="robot id, 1..16 (streaming needs 1..8)")
    p.add_argument("--ip", required=True, help="the robot's IPv4 address")
    marker_args(p)
    p.set_defaults(func=cmd_robots_add)
    p = rsub.add_parser("modify", help="change a robot's IP address or marker images")
    db_arg(p)
    p.add_argument("--id", type=_robot_id, required=True)
    p.add_argument("--ip", default=None)
    marker_args(p)
    p.add_argument("--regenerate", action="store_true", help="store the id's generated marker views again")
    p.set_defaults(func=cmd_robots_modify)
    p = rsub.add_parser("remove", help="delete a robot and its marker images")
    db_arg(p)
    p.add_argument("--id", type=_robot_id, required=True)
    p.set_defaults(func=cmd_robots_remove)

    vs = subparsers.add_parser("visual-server", help="run the visual server (thesis §5.3) on recorded frames")
    src = vs.add_mutually_exclusive_group(required=True)
    src.add_argument("--video", type=Path, help="a video file (OpenCV VideoCapture)")
    src.add_argument("--images", type=Path, help="a folder of frames, taken in sorted name order")
    vs.add_argument("--calibration", type=Path, required=True, help="camera calibration (FileStorage YAML)")
    vs.add_argument("--db", type=Path, required=True, help="robot database (SQLite file)")
    vs.add_argument("--send", default=None, metavar="udp://HOST:PORT", help="send each datagram by UDP")
    vs.add_argument("--print", action="store_true", help="print each localisation (default without --send)")
    vs.add_argument("--fps", type=_positive_float, default=None,
                    help="frame rate of the recording (default: the video's, 10 for --images)")
    vs.add_argument("--latency", type=_non_negative_float, default=RECOGNITION_LATENCY_S,
                    help=f"recognition time per frame, s (default {RECOGNITION_LATENCY_S}; frames that "
                         f"arrive while busy are skipped; 0 recognises every frame)")
    vs.add_argument("--threaded", action="store_true",
                    help="run the real producer/sender threads (wall-clock times) instead of lock-step")
    vs.add_argument("--goal-px", type=_goal, action="append", default=[], metavar="ID,X,Y[,DEG]",
                    help="a goal in floor pixels with firmware heading in degrees (repeat)")
    vs.add_argument("--goal-cm", type=_goal, action="append", default=[], metavar="ID,X,Y[,DEG]",
                    help="a goal in firmware cm (X right, Y down from the top-left) (repeat)")
    vs.add_argument("--goals-from-image", type=Path, default=None, metavar="IMAGE",
                    help="set goals from a photo of the robots placed at their goals")
    vs.set_defaults(func=cmd_visual_server)


def build_parser() -> argparse.ArgumentParser:
    parser = HintingParser(prog="rain-twin", description="visual server commands (§5.3)")
    add_vision_commands(parser.add_subparsers(dest="command", required=True))
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the vision commands alone (``python -m rain_twin.apps.vision_cli``), as ``rain-twin`` would."""
    return run_command(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
