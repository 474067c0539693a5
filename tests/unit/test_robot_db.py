"""The robot database (§5.3): round trips and the errors a user can cause."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from rain_twin.core.errors import UserError
from rain_twin.vision.robot_db import (
    APPLICATION_ID,
    SCHEMA_VERSION,
    RobotDB,
    RobotRecord,
)


def _markers(seed: int, n: int = 3, shape=(24, 32)) -> list[tuple[float, np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [(360.0 * k / n, rng.integers(0, 256, size=shape, dtype=np.uint8)) for k in range(n)]


def test_round_trip_ids_ips_markers(tmp_path):
    path = tmp_path / "robots.db"
    gray = _markers(1)
    colour = _markers(2, n=4, shape=(16, 20, 3))
    with RobotDB(path) as db:
        db.add_robot(3, "172.16.1.3", colour)
        db.add_robot(1, "172.16.1.1", gray)
    with RobotDB(path, create=False) as db:     # reopened from disk
        assert db.robots() == [RobotRecord(1, "172.16.1.1", 3), RobotRecord(3, "172.16.1.3", 4)]
        for want, got in ((gray, db.markers(1)), (colour, db.markers(3))):
            assert [o for o, _ in got] == [o for o, _ in want]
            for (_, a), (_, b) in zip(want, got):
                assert b.dtype == np.uint8 and b.shape == a.shape
                np.testing.assert_array_equal(a, b)
        by_id = db.markers_by_id()
        assert sorted(by_id) == [1, 3] and len(by_id[3]) == 4


def test_schema_is_versioned(tmp_path):
    path = tmp_path / "robots.db"
    RobotDB(path).close()
    con = sqlite3.connect(path)
    assert con.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    assert con.execute("PRAGMA application_id").fetchone()[0] == APPLICATION_ID
    con.close()


def test_update_and_remove(tmp_path):
    with RobotDB(tmp_path / "r.db") as db:
        db.add_robot(2, "10.0.0.2", _markers(3))
        new = _markers(4, n=2)
        db.update_robot(2, ip="10.0.0.22")
        assert db.robots() == [RobotRecord(2, "10.0.0.22", 3)]
        db.update_robot(2, markers=new)
        got = db.markers(2)
        assert [o for o, _ in got] == [0.0, 180.0]
        np.testing.assert_array_equal(got[1][1], new[1][1])
        db.remove_robot(2)
        assert db.robots() == []
        # the markers went with it (ON DELETE CASCADE)
        assert db._conn.execute("SELECT count(*) FROM marker").fetchone()[0] == 0


@pytest.mark.parametrize("robot_id, match", [(0, "outside 1..16"), (17, "outside 1..16"),
                                             ("3", "not an integer"), (True, "not an integer")])
def test_rejects_bad_ids(tmp_path, robot_id, match):
    with RobotDB(tmp_path / "r.db") as db, pytest.raises(UserError, match=match):
        db.add_robot(robot_id, "10.0.0.1", _markers(0))


@pytest.mark.parametrize("ip", ["10.0.0", "256.1.1.1", "robot-1", "", "::1"])
def test_rejects_malformed_ip(tmp_path, ip):
    with RobotDB(tmp_path / "r.db") as db, pytest.raises(UserError, match="not a dotted IPv4"):
        db.add_robot(1, ip, _markers(0))


def test_rejects_duplicates_and_unknown(tmp_path):
    path = tmp_path / "r.db"
    with RobotDB(path) as db:
        db.add_robot(1, "10.0.0.1", _markers(0))
        with pytest.raises(UserError, match="robot 1 already exists"):
            db.add_robot(1, "10.0.0.9", _markers(0))
        with pytest.raises(UserError, match="10.0.0.1 already belongs to robot 1"):
            db.add_robot(2, "10.0.0.1", _markers(0))
        for call in (lambda: db.remove_robot(5), lambda: db.markers(5), lambda: db.update_robot(5, ip="1.2.3.4")):
            with pytest.raises(UserError, match=r"no robot 5 \(robots in it: 1\)"):
                call()
        assert db.robots() == [RobotRecord(1, "10.0.0.1", 3)]   # nothing half-written


@pytest.mark.parametrize("markers, match", [
    ([], "at least one marker"),
    ([(0.0, np.zeros((4, 4), np.float32))], "expected 8-bit"),
    ([(0.0, np.zeros((4, 4, 2), np.uint8))], "expected HxW"),
    ([(360.0, np.zeros((4, 4), np.uint8))], r"outside \[0, 360\)"),
    ([(90.0, np.zeros((4, 4), np.uint8)), (90.0, np.ones((4, 4), np.uint8))], "given twice"),
    ([np.zeros((4, 4), np.uint8)], r"expected \(orientation_deg, image\)"),
])
def test_rejects_bad_markers(tmp_path, markers, match):
    with RobotDB(tmp_path / "r.db") as db:
        with pytest.raises(UserError, match=match):
            db.add_robot(1, "10.0.0.1", markers)
        assert db.robots() == []


def test_file_that_is_not_a_robot_db(tmp_path):
    junk = tmp_path / "notes.db"
    junk.write_text("hello, this is not SQLite at all " * 10)
    with pytest.raises(UserError, match=f"{junk}.*not an SQLite robot database"):
        RobotDB(junk)
    other = tmp_path / "other.sqlite"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE t (x)")
    con.commit()
    con.close()
    with pytest.raises(UserError, match=f"{other}.*not a rain-twin robot database"):
        RobotDB(other)
    with pytest.raises(UserError, match="no such file"):
        RobotDB(tmp_path / "missing.db", create=False)
    with pytest.raises(UserError, match="is a directory"):
        RobotDB(tmp_path)
    with pytest.raises(UserError, match="does not exist"):
        RobotDB(tmp_path / "nope" / "r.db")


def test_newer_schema_is_refused(tmp_path):
    path = tmp_path / "r.db"
    RobotDB(path).close()
    con = sqlite3.connect(path)
    con.execute("PRAGMA user_version = 99")
    con.commit()
    con.close()
    with pytest.raises(UserError, match="schema version 99"):
        RobotDB(path)


def _tampered(tmp_path, *statements: str):
    """A robot database as RobotDB makes it, then changed behind its back by ``statements``."""
    path = tmp_path / "r.db"
    with RobotDB(path) as db:
        db.add_robot(1, "10.0.0.1", _markers(0))
    con = sqlite3.connect(path)
    con.execute("PRAGMA foreign_keys = OFF")
    for s in statements:
        con.execute(s)
    con.commit()
    con.close()
    return path


def test_the_right_application_id_without_the_tables_is_refused(tmp_path):
    path = tmp_path / "ids_only.db"
    con = sqlite3.connect(path)
    con.execute(f"PRAGMA application_id = {APPLICATION_ID}")
    con.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
    con.commit()
    con.close()
    with pytest.raises(UserError, match=f"robot database {path}: no table 'robot' .*a damaged file"):
        RobotDB(path, create=False)
    path = _tampered(tmp_path, "DROP TABLE marker", "CREATE TABLE marker (robot_id, png)")
    with pytest.raises(UserError, match="table 'marker' has no column orientation_deg"):
        RobotDB(path, create=False)


@pytest.mark.parametrize("statement, match", [
    ("UPDATE robot SET id = 99", "a robot row has id 99"),
    ("UPDATE robot SET ip = 'x' || ip", "robot 1 has IP address 'x10.0.0.1'"),
    ("UPDATE marker SET png = x'00'", "robot 1 marker at 0.0 deg: the marker image is not a PNG"),
    ("UPDATE marker SET orientation_deg = 'abc' WHERE orientation_deg = 0",
     "robot 1 marker at abc deg: orientation outside"),
])
def test_rows_it_could_not_have_written_are_refused(tmp_path, statement, match):
    path = _tampered(tmp_path, "PRAGMA ignore_check_constraints = ON", statement)
    with RobotDB(path, create=False) as db, pytest.raises(UserError, match=match):
        db.markers_by_id()


def test_a_marker_png_bomb_in_the_file_is_refused_before_decoding(tmp_path, monkeypatch):
    from test_images import png_bomb

    path = _tampered(tmp_path)
    con = sqlite3.connect(path)
    con.execute("UPDATE marker SET png = ?", (png_bomb(),))
    con.commit()
    con.close()
    monkeypatch.setattr("cv2.imdecode", lambda *a: pytest.fail("decoded"))
    with RobotDB(path, create=False) as db, pytest.raises(UserError, match="declares 30000x30000 px"):
        db.markers(1)


def test_a_huge_marker_blob_is_refused_before_it_is_read(tmp_path, monkeypatch):
    from rain_twin.vision import robot_db

    path = _tampered(tmp_path, "UPDATE marker SET png = zeroblob(4096)")
    monkeypatch.setattr(robot_db, "MAX_IMAGE_BYTES", 1000)
    with RobotDB(path, create=False) as db, pytest.raises(UserError, match="a marker PNG of 4096 bytes, more than"):
        db.markers(1)


def test_too_many_markers_are_refused(tmp_path):
    from rain_twin.vision.robot_db import MAX_MARKERS_PER_ROBOT

    many = [(k * 0.1, np.zeros((2, 2), np.uint8)) for k in range(MAX_MARKERS_PER_ROBOT + 1)]
    with RobotDB(tmp_path / "r.db") as db, pytest.raises(UserError, match=f"more than {MAX_MARKERS_PER_ROBOT}"):
        db.add_robot(1, "10.0.0.1", many)


def test_a_read_only_database_is_named_as_such(tmp_path, monkeypatch):
    path = _tampered(tmp_path)
    connect = sqlite3.connect
    # as a file without write permission opens (the tests may run as root, whom chmod does not stop)
    monkeypatch.setattr(sqlite3, "connect", lambda p, **kw: connect(f"file:{p}?mode=ro", uri=True, **kw))
    with RobotDB(path) as db:
        with pytest.raises(UserError, match=f"robot database {path}: cannot add robot 2: the file or its folder "
                                            "is read-only"):
            db.add_robot(2, "10.0.0.2", _markers(1))
        with pytest.raises(UserError, match="cannot remove robot 1: .*read-only"):
            db.remove_robot(1)
    (tmp_path / "new.db").write_bytes(b"")
    with pytest.raises(UserError, match="new.db: cannot open it: the file or its folder is read-only"):
        RobotDB(tmp_path / "new.db")


def test_a_locked_database_says_so_and_which_file(tmp_path, monkeypatch):
    from rain_twin.vision import robot_db

    path = _tampered(tmp_path)
    monkeypatch.setattr(robot_db, "LOCK_TIMEOUT_S", 0.05)
    other = sqlite3.connect(path)
    other.execute("BEGIN EXCLUSIVE")            # another process in the middle of a write
    try:
        with pytest.raises(UserError, match=f"robot database {path}: locked by another process"):
            RobotDB(path, create=False)
        other.rollback()
        with RobotDB(path) as db:
            other.execute("BEGIN IMMEDIATE")
            with pytest.raises(UserError, match=f"{path}: locked by another process .*to add robot 2"):
                db.add_robot(2, "10.0.0.2", _markers(1))
    finally:
        other.close()
