"""The visual server's robot database (§5.3): one SQLite file, per robot its id, its IP
address and the images of its marker at several orientations.

The thesis keeps exactly these three things ("l'identificativo, l'indirizzo IP e le
immagini del marker", §5.3, GUI of Fig. 5.7) in an SQLite database managed through Qt;
the twin uses the standard library's :mod:`sqlite3`. Marker images are stored as PNG
(lossless, so an image decodes byte-exact) with their orientation in degrees. What the
orientation is measured against is the marker generator's and the recogniser's business;
the database only keeps the number beside the picture.

Layout (``PRAGMA user_version`` = :data:`SCHEMA_VERSION`, ``PRAGMA application_id`` =
:data:`APPLICATION_ID` marks the file as a robot database)::

    robot(id INTEGER PRIMARY KEY 1..16, ip TEXT UNIQUE)
    marker(robot_id -> robot.id ON DELETE CASCADE, orientation_deg REAL, png BLOB,
           PRIMARY KEY (robot_id, orientation_deg))

Ids run 1..:data:`MAX_DB_ROBOT_ID` (16: a database may hold more robots than one run streams), but the
firmware's bit masks hold one byte (``CAC_initParam``: ``numRobot < 9``), so only ids
1..8 can be streamed; :class:`rain_twin.vision.server.VisualServer` refuses the others.

Every mistake a user can make (bad id, bad IP, duplicate, unknown robot, a file that is
not a robot database, one that lacks its tables or holds rows it could not have written, a
file another process holds locked or that cannot be written) raises
:class:`rain_twin.core.errors.UserError` naming the path. A marker PNG is checked by its
header before it is decoded (:mod:`rain_twin.vision.images`), whether it comes from the
caller or from the file.
"""

from __future__ import annotations

import ipaddress
import math
import sqlite3
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from rain_twin.core.errors import UserError
from rain_twin.vision.images import MAX_IMAGE_BYTES, MAX_MARKER_PIXELS, check_declared

SCHEMA_VERSION = 1
APPLICATION_ID = 0x5241494E        # "RAIN" in ASCII: tells a robot DB from any other SQLite file
MIN_ROBOT_ID = 1
MAX_DB_ROBOT_ID = 16               # the DB's range; the firmware's masks stop at 8 (protocol.MAX_ROBOTS)
# Marker images per robot: the thesis stores "several orientations" (§5.3) and the twin 8, 45 deg
# apart (markers.VIEW_ANGLES_DEG); one per 5 deg is 72. The recogniser computes SIFT on each at start,
# so the bound keeps a database's start-up time bounded too.
MAX_MARKERS_PER_ROBOT = 72
# How long a write waits for another process's lock before it is reported: sqlite3.connect's own
# default (5 s, Python's sqlite3 docs), stated here because the message names it.
LOCK_TIMEOUT_S = 5.0
_TABLES = {"robot": ("id", "ip"), "marker": ("robot_id", "orientation_deg", "png")}

_SCHEMA = """
CREATE TABLE robot (
    id INTEGER PRIMARY KEY CHECK (id BETWEEN 1 AND 16),
    ip TEXT NOT NULL UNIQUE
);
CREATE TABLE marker (
    robot_id INTEGER NOT NULL REFERENCES robot(id) ON DELETE CASCADE,
    orientation_deg REAL NOT NULL CHECK (orientation_deg >= 0 AND orientation_deg < 360),
    png BLOB NOT NULL,
    PRIMARY KEY (robot_id, orientation_deg)
);
"""

Marker = tuple[float, np.ndarray]   # (orientation in degrees, 8-bit image: HxW, HxWx3 or HxWx4)


@dataclass(frozen=True)
class RobotRecord:
    """One row of the robot table, as the GUI of Fig. 5.7(a) lists it."""

    robot_id: int
    ip: str
    n_markers: int


def _encode_png(img: np.ndarray, where: str) -> bytes:
    img = np.asarray(img)
    if img.dtype != np.uint8:
        raise UserError(f"{where}: marker image has dtype {img.dtype}, expected 8-bit (uint8)")
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] in (1, 3, 4))) or img.size == 0:
        raise UserError(f"{where}: marker image has shape {img.shape}, expected HxW, HxWx3 or HxWx4")
    if img.shape[0] * img.shape[1] > MAX_MARKER_PIXELS:
        raise UserError(f"{where}: marker image of {img.shape[1]}x{img.shape[0]} px, more than the "
                        f"{MAX_MARKER_PIXELS / 1e6:.1f} megapixels a marker may have")
    ok, buf = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover - OpenCV always encodes a valid uint8 image
        raise UserError(f"{where}: OpenCV could not encode the marker image as PNG")
    return buf.tobytes()


def _decode_png(blob: object, where: str) -> np.ndarray:
    if not isinstance(blob, bytes) or not blob.startswith(b"\x89PNG"):
        raise UserError(f"{where}: the marker image is not a PNG")
    if len(blob) > MAX_IMAGE_BYTES:
        raise UserError(f"{where}: the marker PNG has {len(blob)} bytes, more than {MAX_IMAGE_BYTES // 2**20} MiB")
    check_declared(blob, where, MAX_MARKER_PIXELS)
    img = cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise UserError(f"{where}: the marker PNG does not decode")
    return img


class RobotDB:
    """The robot database at ``path`` (SQLite). Use as a context manager, or call :meth:`close`.

    ``create=True`` makes the file (and its schema) when it does not exist or is empty;
    ``create=False`` requires an existing robot database.
    """

    def __init__(self, path: str | Path, *, create: bool = True) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            raise UserError(f"robot database {self.path}: is a directory, expected an SQLite file")
        try:
            exists = self.path.exists() and self.path.stat().st_size > 0
        except OSError as exc:
            raise UserError(f"robot database {self.path}: cannot reach it ({exc.strerror or exc})") from None
        if not exists and not create:
            if self.path.exists():
                raise UserError(f"robot database {self.path}: the file is empty (0 bytes), not a robot database "
                                f"(add a robot to it with `rain-twin robots add`)")
            raise UserError(f"robot database {self.path}: no such file (create it with `rain-twin robots add`)")
        if not self.path.parent.is_dir():
            raise UserError(f"robot database {self.path}: folder {self.path.parent} does not exist")
        try:
            self._conn = sqlite3.connect(self.path, timeout=LOCK_TIMEOUT_S)
        except sqlite3.Error as exc:
            raise self._error(exc, "open it") from None
        try:
            self._conn.execute("PRAGMA foreign_keys = ON")
            self._check_or_init()
        except sqlite3.OperationalError as exc:      # locked, read-only, unopenable: the file may be fine
            self._conn.close()
            raise self._error(exc, "open it") from None
        except sqlite3.DatabaseError as exc:
            self._conn.close()
            raise UserError(f"robot database {self.path}: not an SQLite robot database ({exc})") from None
        except UserError:
            self._conn.close()
            raise

    def _error(self, exc: sqlite3.Error, doing: str) -> UserError:
        """SQLite's error as one line that says what it means for this file."""
        text = str(exc)
        low = text.lower()
        if "locked" in low or "busy" in low:
            return UserError(f"robot database {self.path}: locked by another process (waited {LOCK_TIMEOUT_S:g} s "
                             f"to {doing}; SQLite: {text}); let that process finish, then try again")
        if "readonly" in low or "read-only" in low:
            return UserError(f"robot database {self.path}: cannot {doing}: the file or its folder is read-only "
                             f"(SQLite: {text})")
        if "unable to open" in low:
            return UserError(f"robot database {self.path}: cannot {doing} (SQLite: {text}; check the permissions "
                             f"of the file and of its folder)")
        return UserError(f"robot database {self.path}: cannot {doing} (SQLite: {text})")

    @contextmanager
    def _sql(self, doing: str) -> Iterator[None]:
        try:
            yield
        except sqlite3.Error as exc:
            raise self._error(exc, doing) from None

    def _check_or_init(self) -> None:
        app_id = self._conn.execute("PRAGMA application_id").fetchone()[0]
        version = self._conn.execute("PRAGMA user_version").fetchone()[0]
        n_tables = self._conn.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]
        if app_id == 0 and version == 0 and n_tables == 0:
            with self._conn:
                self._conn.executescript(_SCHEMA)
                self._conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
                self._conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            return
        if app_id != APPLICATION_ID:
            raise UserError(f"robot database {self.path}: an SQLite file but not a rain-twin robot "
                            f"database (application_id {app_id:#x}, expected {APPLICATION_ID:#x})")
        if version != SCHEMA_VERSION:
            raise UserError(f"robot database {self.path}: schema version {version}, this rain-twin "
                            f"reads version {SCHEMA_VERSION}")
        layout = "; ".join(f"{t}({', '.join(c)})" for t, c in _TABLES.items())
        for table, columns in _TABLES.items():
            have = {row[1] for row in self._conn.execute(f"PRAGMA table_info({table})")}
            missing = [c for c in columns if c not in have]
            if not have:
                raise UserError(f"robot database {self.path}: no table {table!r} (a robot database holds "
                                f"{layout}): a damaged file")
            if missing:
                raise UserError(f"robot database {self.path}: table {table!r} has no column "
                                f"{', '.join(missing)} (a robot database holds {layout}): a damaged file")

    # --- context manager ------------------------------------------------------------
    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> RobotDB:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- validation -----------------------------------------------------------------
    def _check_id(self, robot_id: int) -> int:
        if isinstance(robot_id, bool) or not isinstance(robot_id, (int, np.integer)):
            raise UserError(f"robot database {self.path}: robot id {robot_id!r} is not an integer")
        robot_id = int(robot_id)
        if not MIN_ROBOT_ID <= robot_id <= MAX_DB_ROBOT_ID:
            raise UserError(f"robot database {self.path}: robot id {robot_id} outside "
                            f"{MIN_ROBOT_ID}..{MAX_DB_ROBOT_ID}")
        return robot_id

    def _check_ip(self, ip: str) -> str:
        try:
            return str(ipaddress.IPv4Address(str(ip).strip()))
        except ValueError:
            raise UserError(f"robot database {self.path}: IP address {ip!r} is not a dotted IPv4 "
                            f"address (expected e.g. 172.16.1.1; the motes run uIP over IPv4)") from None

    def _check_markers(self, robot_id: int, markers: Iterable[Marker]) -> list[tuple[float, bytes]]:
        rows: list[tuple[float, bytes]] = []
        seen: set[float] = set()
        for k, item in enumerate(markers):
            where = f"robot database {self.path}: robot {robot_id} marker #{k}"
            try:
                orientation, img = item
                orientation = float(orientation)
            except (TypeError, ValueError):
                raise UserError(f"{where}: expected (orientation_deg, image)") from None
            if not math.isfinite(orientation) or not 0.0 <= orientation < 360.0:
                raise UserError(f"{where}: orientation {orientation} deg outside [0, 360)")
            if orientation in seen:
                raise UserError(f"{where}: orientation {orientation} deg given twice")
            seen.add(orientation)
            rows.append((orientation, _encode_png(img, where)))
            if len(rows) > MAX_MARKERS_PER_ROBOT:
                raise UserError(f"robot database {self.path}: robot {robot_id}: more than {MAX_MARKERS_PER_ROBOT} "
                                f"marker images (one per 5 deg; the twin's views are 8)")
        if not rows:
            raise UserError(f"robot database {self.path}: robot {robot_id} needs at least one marker "
                            f"image (the recogniser has nothing to match otherwise)")
        return rows

    def _exists(self, robot_id: int) -> bool:
        with self._sql("read it"):
            return self._conn.execute("SELECT 1 FROM robot WHERE id = ?", (robot_id,)).fetchone() is not None

    def _check_ip_free(self, ip: str, robot_id: int) -> None:
        with self._sql("read it"):
            row = self._conn.execute("SELECT id FROM robot WHERE ip = ? AND id != ?", (ip, robot_id)).fetchone()
        if row is not None:
            raise UserError(f"robot database {self.path}: IP address {ip} already belongs to robot {row[0]}")

    # --- the Add/Modify/Delete buttons of Fig. 5.7 ----------------------------------------
    def add_robot(self, robot_id: int, ip: str, markers: list[Marker]) -> None:
        """Add a robot with its IP address and its marker images (orientation in degrees, image)."""
        robot_id = self._check_id(robot_id)
        ip = self._check_ip(ip)
        rows = self._check_markers(robot_id, markers)
        if self._exists(robot_id):
            raise UserError(f"robot database {self.path}: robot {robot_id} already exists "
                            f"(remove it first, or modify it)")
        self._check_ip_free(ip, robot_id)
        with self._sql(f"add robot {robot_id}"), self._conn:
            self._conn.execute("INSERT INTO robot (id, ip) VALUES (?, ?)", (robot_id, ip))
            self._conn.executemany("INSERT INTO marker (robot_id, orientation_deg, png) VALUES (?, ?, ?)",
                                   [(robot_id, o, png) for o, png in rows])

    def update_robot(self, robot_id: int, ip: str | None = None, markers: list[Marker] | None = None) -> None:
        """Change a robot's IP address and/or replace its whole set of marker images."""
        robot_id = self._require(robot_id)
        ip = None if ip is None else self._check_ip(ip)
        rows = None if markers is None else self._check_markers(robot_id, markers)
        if ip is not None:
            self._check_ip_free(ip, robot_id)
        with self._sql(f"modify robot {robot_id}"), self._conn:
            if ip is not None:
                self._conn.execute("UPDATE robot SET ip = ? WHERE id = ?", (ip, robot_id))
            if rows is not None:
                self._conn.execute("DELETE FROM marker WHERE robot_id = ?", (robot_id,))
                self._conn.executemany("INSERT INTO marker (robot_id, orientation_deg, png) VALUES (?, ?, ?)",
                                       [(robot_id, o, png) for o, png in rows])

    def remove_robot(self, robot_id: int) -> None:
        """Delete a robot and its marker images."""
        robot_id = self._require(robot_id)
        with self._sql(f"remove robot {robot_id}"), self._conn:
            self._conn.execute("DELETE FROM robot WHERE id = ?", (robot_id,))

    def _require(self, robot_id: int) -> int:
        robot_id = self._check_id(robot_id)
        if not self._exists(robot_id):
            known = ", ".join(str(r.robot_id) for r in self.robots()) or "none"
            raise UserError(f"robot database {self.path}: no robot {robot_id} (robots in it: {known})")
        return robot_id

    # --- queries ----------------------------------------------------------------------
    def robots(self) -> list[RobotRecord]:
        """All robots, by id; a row this class could not have written is a UserError (a damaged file)."""
        with self._sql("read it"):
            rows = self._conn.execute(
                "SELECT r.id, r.ip, count(m.robot_id) FROM robot r LEFT JOIN marker m ON m.robot_id = r.id "
                "GROUP BY r.id ORDER BY r.id LIMIT ?", (MAX_DB_ROBOT_ID + 1,)).fetchall()
        out = []
        for i, ip, n in rows:
            if isinstance(i, bool) or not isinstance(i, int) or not MIN_ROBOT_ID <= i <= MAX_DB_ROBOT_ID:
                raise UserError(f"robot database {self.path}: a robot row has id {repr(i)[:40]}, expected "
                                f"{MIN_ROBOT_ID}..{MAX_DB_ROBOT_ID}: a damaged file")
            try:
                good = isinstance(ip, str) and str(ipaddress.IPv4Address(ip)) == ip
            except ValueError:
                good = False
            if not good:
                raise UserError(f"robot database {self.path}: robot {i} has IP address {repr(ip)[:40]}, expected "
                                f"a dotted IPv4 address: a damaged file")
            out.append(RobotRecord(i, ip, int(n)))
        return out

    def markers(self, robot_id: int) -> list[Marker]:
        """A robot's marker images, by orientation, decoded from PNG (each checked by its header first)."""
        robot_id = self._require(robot_id)
        with self._sql("read it"):
            n, longest = self._conn.execute("SELECT count(*), max(length(png)) FROM marker WHERE robot_id = ?",
                                            (robot_id,)).fetchone()
            if n > MAX_MARKERS_PER_ROBOT:
                raise UserError(f"robot database {self.path}: robot {robot_id} has {n} marker images, more than "
                                f"{MAX_MARKERS_PER_ROBOT}")
            if isinstance(longest, int) and longest > MAX_IMAGE_BYTES:      # refused before it is read
                raise UserError(f"robot database {self.path}: robot {robot_id} has a marker PNG of {longest} bytes, "
                                f"more than {MAX_IMAGE_BYTES // 2**20} MiB")
            rows = self._conn.execute("SELECT orientation_deg, png FROM marker WHERE robot_id = ? "
                                      "ORDER BY orientation_deg", (robot_id,)).fetchall()
        out: list[Marker] = []
        for o, png in rows:
            where = f"robot database {self.path}: robot {robot_id} marker at {str(o)[:40]} deg"
            if (isinstance(o, bool) or not isinstance(o, (int, float)) or not math.isfinite(o)
                    or not 0.0 <= o < 360.0):
                raise UserError(f"{where}: orientation outside [0, 360): a damaged file")
            out.append((float(o), _decode_png(png, where)))
        return out

    def markers_by_id(self) -> dict[int, list[Marker]]:
        """``{robot_id: markers}`` for every robot: what ``SiftRecognizer`` is built from."""
        return {r.robot_id: self.markers(r.robot_id) for r in self.robots()}
