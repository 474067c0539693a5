"""Your own COAC and localiser, named by dotted path: the interfaces and how a path resolves.

A scenario names a COAC (``[policy] coac``, an ``[[events]]`` rebind) or a localiser
(``[localization] recognizer``) either by a built-in name or by a dotted path
``"module:Class"`` (or ``"module.Class"``). A plug-in is code, and it runs only when the user
asked for it: a path is first only found (:func:`locate`: a module or package inside the
scenario file's folder, its resolved file checked to stay inside it, else an installed module on
``sys.path``; a dotted name of identifiers, :func:`path_problem`), then, once the whole file
is valid and only if the user trusts its plug-ins (``--trust-plugins``, ``trust_plugins=True``),
imported; untrusted, the file is refused naming the module file that would run
(:func:`untrusted`). ``module`` may also be a ``.py`` file name in that folder. The class must
implement the interface below; a path that does not import (whatever its code raises, SystemExit
included), or a class that does not implement it, is a :class:`~rain_twin.core.errors.UserError`
(one line naming the file and the class, exit 2 from the CLI); what a plug-in raises while the
run calls it is a :class:`~rain_twin.core.errors.PluginError`, which ends the run with its log
finished (apps/run.py). What the class shows is checked
at load: which operations are processes (generator functions, :data:`ICOAC_OPERATIONS`) and the
parameters of each (``inspect.signature``); what only shows when it runs (a process result that
is no generator, a yield that is no ``Wait``) the TMote's main process checks as it runs it
(tmote/main_process.py ``PudpProcess._coac_process``).

The interfaces are the ones the real parts have (docs/guide/python.md has complete examples):

* :class:`ICoac` -- CRTK's ``icoac`` (A.1.1, §4.1.3): what the TMote's main process calls.
  A COAC is constructed as ``cls(bus, memory, **coac_kwargs)`` with the robot's
  :class:`I2CMaster` (the TMote's bus to PSoC_APF 0x11, PSoC_GRP 0x10) and the
  :class:`~rain_twin.tmote.coac.CoacMemory` every COAC variant of one robot shares
  (so a rebind keeps the goal and the localisation tables). Subclassing
  :class:`~rain_twin.tmote.coac.CoacBase` gives everything but ``COAC_start``.
* :class:`FrameLocaliser` -- the visual server's recogniser (§5.3): it gets each
  (webcam-processed) overhead frame and the robots' last poses, and returns fixes in the
  world frame. Constructed as ``cls(setup)`` with a :class:`LocaliserSetup`.
* :class:`PoseLocaliser` -- for truth mode: it gets the true poses and returns fixes
  (the built-in adds the recogniser's measured noise). Constructed as ``cls(setup)``.

This module imports nothing of the world: a plug-in sees what its real counterpart sees.
"""

from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import inspect
import keyword
import math
import sys
from collections.abc import Generator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from rain_twin.core.errors import PluginError, UserError, exception_text
from rain_twin.core.errors import value_text as _shown

Pose = tuple[float, float, float]          # (x_m, y_m, theta_rad), world frame


@runtime_checkable
class I2CMaster(Protocol):
    """The TMote's I2C master (hardware/i2c.py ``I2CBus``): each call is a process that
    clocks the bits on simulated time, ``ok = yield from bus.write(addr, data)``."""

    def write(self, addr: int, data: bytes) -> Generator[Any, None, bool]: ...

    def read(self, addr: int, n: int) -> Generator[Any, None, bytes]: ...


@runtime_checkable
class ICoac(Protocol):
    """CRTK's ``icoac`` (A.1.1): ``COAC_start`` and ``COAC_setGoalInt`` are processes."""

    def COAC_initParam(self, IdBot: int, numRobot: int) -> None: ...

    def COAC_start(self) -> Generator[Any, None, int]: ...

    def COAC_setGoalInt(self, status: bytes, threshold: int, len_: int) -> Generator[Any, None, bool]: ...

    def COAC_robPositionInt(self, idBot: int, status: bytes, len_: int) -> None: ...

    def COAC_robotIdentification(self) -> int: ...

    def COAC_robotRecognized(self) -> int: ...


class FixLike(Protocol):
    """One recognised robot (vision/recognizer.py ``Fix`` is one)."""

    robot_id: int
    x_m: float
    y_m: float
    theta_rad: float


@dataclass(frozen=True)
class LocaliserSetup:
    """What a localiser is built with: the robots, the camera calibration and the marker
    views of the robot database (vision mode; None in truth mode), and its own generator
    of the run's seed tree."""

    robot_ids: tuple[int, ...]
    calibration: Any = None
    markers: Mapping[int, Sequence[tuple[float, np.ndarray]]] | None = None
    rng: np.random.Generator | None = None


@runtime_checkable
class FrameLocaliser(Protocol):
    """Recognises robots in one overhead frame (RGB, H x W x 3 uint8)."""

    def detect(self, image: np.ndarray, predicted: Mapping[int, Pose] | None = None) -> list[FixLike]: ...


@runtime_checkable
class PoseLocaliser(Protocol):
    """Localises from the true poses (truth mode): returns the fixes to send."""

    def locate(self, t_s: float, true_poses: Mapping[int, Pose]) -> list[FixLike]: ...


def is_dotted(name: str) -> bool:
    """Whether ``name`` is a dotted path rather than a built-in name."""
    return ":" in name or "." in name


# A plug-in's dotted path is bounded before anything looks for it: each part becomes a file or
# folder name (``part.py``), and Linux's NAME_MAX is 255 bytes (POSIX <limits.h>): 100 bytes of UTF-8
# leave room for the suffix (a 300-character part made the stat fail with ENAMETOOLONG). 256
# characters in all hold a class nested a few packages deep; the examples' longest is 31.
MAX_PLUGIN_PATH_CHARS = 256
MAX_PLUGIN_PART_BYTES = 100
PATH_FORM = "a dotted name of Python identifiers, found in the scenario file's folder or installed"


def path_problem(path: str) -> str | None:
    """What is wrong with ``path`` as a plug-in's dotted path (its form alone; nothing is looked
    up), or None. It names a module inside the scenario file's folder or on ``sys.path`` and
    cannot leave them: no leading dot (a relative name), no empty part, no ``/`` or ``\\``, no
    ``..``, only identifiers, within :data:`MAX_PLUGIN_PATH_CHARS` and :data:`MAX_PLUGIN_PART_BYTES`."""
    if len(path) > MAX_PLUGIN_PATH_CHARS:
        return f"{len(path)} characters (at most {MAX_PLUGIN_PATH_CHARS})"
    mod, _, attr = path.partition(":") if ":" in path else path.rpartition(".")
    if mod.endswith(".py"):              # "module.py:Class": the file module.py in the folder
        mod = mod[:-3]
    if "/" in path or "\\" in path:
        return "a '/' or '\\' in it: a module is named by dots, not by a file path"
    if mod.startswith("."):
        return "a leading dot: relative names are not plug-ins"
    if not mod or not attr:
        return "no module or no class"
    parts = mod.split(".")
    if "" in parts:
        return "an empty part (two dots in a row)"
    for part in (*parts, attr):
        if not part.isidentifier() or keyword.iskeyword(part):
            return f"{part[:40]!r} is not a Python identifier"
        if len(part.encode("utf-8")) > MAX_PLUGIN_PART_BYTES:
            return f"a part of {len(part.encode('utf-8'))} bytes (at most {MAX_PLUGIN_PART_BYTES})"
    return None


def _split(path: str, what: str) -> tuple[str, str]:
    problem = path_problem(path)
    if problem is not None:
        raise UserError(f"{what} = {_shown(path)}: expected 'module:Class' (or 'module.Class'), {PATH_FORM}; "
                        f"got {problem}")
    mod, _, attr = path.partition(":") if ":" in path else path.rpartition(".")
    return (mod[:-3] if mod.endswith(".py") else mod), attr


@dataclass(frozen=True)
class PluginSource:
    """Where a plug-in's dotted path leads, found without running any of its code: ``file`` is
    the module file it would import (``in_folder``: from the scenario file's folder), ``attr``
    the class it would use."""

    what: str                  # the key that names it, for messages ("policy.coac")
    path: str                  # as written ("mine:Good")
    module: str
    attr: str
    file: str
    in_folder: bool


def locate(path: str, base_dir: Path | str | None = None, *, what: str = "policy.coac") -> PluginSource:
    """Where ``path`` leads, checked, and nothing imported: a module or package inside
    ``base_dir`` (the scenario file's folder; its resolved file must stay inside it, symlinks
    followed), else an installed module found on ``sys.path`` by name. UserError otherwise."""
    mod, attr = _split(path, what)
    parts = mod.split(".")
    if base_dir is not None:
        try:
            base = Path(base_dir).resolve()
            for cand in (base.joinpath(*parts[:-1], parts[-1] + ".py"), base.joinpath(*parts, "__init__.py")):
                if not cand.is_file():
                    continue
                real = cand.resolve(strict=True)
                if not real.is_relative_to(base):
                    raise UserError(f"{what} = {path!r}: {cand} resolves to {real}, outside the scenario file's "
                                    f"folder {base}: a plug-in loads only from that folder or as an installed module")
                return PluginSource(what, path, mod, attr, str(real), True)
        except OSError as exc:
            raise UserError(f"{what} = {path!r}: cannot look for it in {base_dir} ({exc.strerror or exc})") from None
    origin = _installed(parts)
    if origin is None:
        where = f"{base_dir} or " if base_dir is not None else ""
        raise UserError(f"{what} = {path!r}: no module {mod!r} in {where}sys.path")
    return PluginSource(what, path, mod, attr, origin, False)


def _installed(parts: list[str]) -> str | None:
    """The file an import of ``parts`` from ``sys.path`` would load (its spec's origin), found as
    the import system finds it but without importing a parent package (importlib.util.find_spec
    of a dotted name would run the parents' ``__init__``); None if there is none."""
    search: Any = None
    spec = None
    try:
        for i in range(len(parts)):
            name = ".".join(parts[:i + 1])
            loaded = sys.modules.get(name)
            if loaded is not None:
                spec, search = getattr(loaded, "__spec__", None), getattr(loaded, "__path__", None)
                if spec is None:
                    return getattr(loaded, "__file__", None) or name
                continue
            if i == 0:
                spec = importlib.util.find_spec(name)
            elif search is None:
                return None                  # the parent is a module, not a package
            else:
                spec = importlib.machinery.PathFinder.find_spec(name, list(search))
            if spec is None:
                return None
            search = spec.submodule_search_locations
    except (ImportError, ValueError, OSError):
        return None
    assert spec is not None
    return spec.origin if spec.origin and spec.origin != "built-in" else ".".join(parts)


def untrusted(sources: Sequence[PluginSource], source: str) -> UserError:
    """The refusal of a scenario whose plug-ins the user did not trust: what would run, and how
    to allow it."""
    shown = [f"{s.what} = {s.path!r} would import {s.file} and use its class {s.attr}" for s in sources[:3]]
    more = f" (and {len(sources) - 3} more)" if len(sources) > 3 else ""
    return UserError(f"{source}: names plug-in code, which would run with your rights: {'; '.join(shown)}{more}; "
                     f"rain-twin runs only what you ask for: if you trust this file and that code, give "
                     f"--trust-plugins (Python: trust_plugins=True)")


def _import(src: PluginSource) -> Any:
    """Import the module ``src`` found (:func:`locate`). Anything it raises as it runs (SystemExit
    and other BaseExceptions too; Ctrl-C's KeyboardInterrupt is let through) is a UserError naming
    the file."""
    what, path = src.what, src.path
    if src.in_folder:
        file = Path(src.file)
        key = f"rain_twin_plugin_{abs(hash(src.file))}_{src.module.replace('.', '_')}"
        if key in sys.modules:
            return sys.modules[key]
        package = [str(file.parent)] if file.name == "__init__.py" else None
        spec = importlib.util.spec_from_file_location(key, file, submodule_search_locations=package)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[key] = module
        try:
            spec.loader.exec_module(module)
        except KeyboardInterrupt:
            del sys.modules[key]
            raise
        except BaseException as exc:
            del sys.modules[key]
            raise UserError(f"{what} = {path!r}: {file} does not import ({exception_text(exc)})") from None
        return module
    try:
        return importlib.import_module(src.module)
    except KeyboardInterrupt:
        raise
    except ModuleNotFoundError as exc:
        raise UserError(f"{what} = {path!r}: module {src.module!r} ({src.file}) does not import "
                        f"(no module {exc.name!r})") from None
    except BaseException as exc:
        raise UserError(f"{what} = {path!r}: module {src.module!r} ({src.file}) does not import "
                        f"({exception_text(exc)})") from None


# What each icoac operation must be (A.1.1, as tmote/main_process.py calls it): whether it is a
# process (a generator function, run by ``yield from``; tmote/main_process.py) and the positional
# parameters it is called with after ``self``.
ICOAC_OPERATIONS: dict[str, tuple[bool, tuple[str, ...]]] = {
    "COAC_initParam": (False, ("IdBot", "numRobot")),
    "COAC_start": (True, ()),
    "COAC_setGoalInt": (True, ("status", "threshold", "len_")),
    "COAC_robPositionInt": (False, ("idBot", "status", "len_")),
    "COAC_robotIdentification": (False, ()),
    "COAC_robotRecognized": (False, ()),
}


def plugin_file(cls: type) -> str:
    """Where ``cls`` is defined (its source file, else its module's name), for a message."""
    try:
        return inspect.getsourcefile(cls) or inspect.getfile(cls)
    except (TypeError, OSError):
        return getattr(cls, "__module__", "?")


# The localiser's methods (FrameLocaliser, PoseLocaliser): plain methods, with these parameters after self.
LOCALISER_OPERATIONS: dict[str, tuple[str, ...]] = {
    "detect": ("image", "predicted"),
    "locate": ("t_s", "true_poses"),
}


def _operation_problem(cls: type, name: str) -> str | None:
    """What is wrong with ``cls.name`` as the icoac operation ``name``, or None."""
    process, params = ICOAC_OPERATIONS[name]
    return _method_problem(cls, name, process, params)


def _method_problem(cls: type, name: str, process: bool, params: tuple[str, ...]) -> str | None:
    """What is wrong with ``cls.name`` as a method with ``params`` (after self) that is (or is
    not) a process, or None."""
    raw = inspect.getattr_static(cls, name)
    takes_self = inspect.isfunction(raw)       # a plain function in the class: its first parameter is self
    fn = raw.__func__ if isinstance(raw, (staticmethod, classmethod)) else raw
    call = f"{name}(self{''.join(', ' + p for p in params)})"
    if process and not inspect.isgeneratorfunction(fn):
        return (f"{call} must be a process: a generator function that yields rain_twin.sim.contiki.Wait "
                f"(or `yield from` the bus) and returns its result; it is a plain function")
    if not process and inspect.isgeneratorfunction(fn):
        return (f"{call} must be a plain method that returns its result (it is called, not run as a process); "
                f"it is a generator")
    try:
        sig = inspect.signature(getattr(cls, name))
    except (TypeError, ValueError):
        return None                      # a builtin or C callable: nothing to check
    try:
        sig.bind(*([None] * (len(params) + takes_self)))
    except TypeError as exc:
        return f"expected {call}, got {name}{sig} ({exc})"
    return None


def _missing(cls: type, proto: type) -> list[str]:
    wanted = [n for n in vars(proto) if not n.startswith("_") and callable(getattr(proto, n))]
    return [n for n in wanted if not callable(getattr(cls, n, None))]


def _class(src: PluginSource) -> Any:
    cls = getattr(_import(src), src.attr, None)
    if not inspect.isclass(cls):
        raise UserError(f"{src.what} = {src.path!r}: module {src.module!r} ({src.file}) has no class {src.attr!r}")
    return cls


def resolve_coac(path: str | PluginSource, base_dir: Path | str | None = None, *, what: str = "policy.coac") -> type:
    """The COAC class named by ``path`` (or found by :func:`locate`), imported now; UserError unless
    it implements :class:`ICoac`. Importing runs the module's code: the caller has the user's
    word for it (scenario.load's ``trust_plugins``)."""
    src = path if isinstance(path, PluginSource) else locate(path, base_dir, what=what)
    what, path, attr = src.what, src.path, src.attr
    cls = _class(src)
    missing = _missing(cls, ICoac)
    if missing:
        raise UserError(f"{what} = {path!r}: {plugin_file(cls)}: class {attr} does not implement icoac "
                        f"(missing {', '.join(missing)}; "
                        f"subclass rain_twin.tmote.coac.CoacBase)")
    if inspect.isabstract(cls) or getattr(cls, "COAC_start", None) is (
            importlib.import_module("rain_twin.tmote.coac").CoacBase.COAC_start):
        raise UserError(f"{what} = {path!r}: {plugin_file(cls)}: class {attr} does not implement COAC_start")
    from rain_twin.tmote.crtk import Component
    if not (isinstance(cls, type) and issubclass(cls, Component)):
        raise UserError(f"{what} = {path!r}: {plugin_file(cls)}: class {attr} is not a CRTK component "
                        f"(subclass rain_twin.tmote.coac.CoacBase)")
    for name in ICOAC_OPERATIONS:
        problem = _operation_problem(cls, name)
        if problem:
            raise UserError(f"{what} = {path!r}: {plugin_file(cls)}: class {attr}: {problem}")
    return cls


def build_coac(cls: type, bus: Any, memory: Any, kwargs: Mapping[str, Any], path: str) -> Any:
    """``cls(bus, memory, **kwargs)``, with a construction failure reported as the plug-in's."""
    try:
        return cls(bus, memory, **kwargs)
    except KeyboardInterrupt:
        raise
    except BaseException as exc:        # SystemExit too: a plug-in does not end the process
        raise PluginError(f"coac {path!r}: {plugin_file(cls)}: class {cls.__name__}: "
                          f"cls(bus, memory, **coac_kwargs) failed ({exception_text(exc)})") from None


def resolve_localiser(path: str | PluginSource, base_dir: Path | str | None = None, *,
                      what: str = "localization.recognizer") -> type:
    """The localiser class named by ``path`` (or found by :func:`locate`), imported now; UserError
    unless it implements :class:`FrameLocaliser` (``detect``) or :class:`PoseLocaliser` (``locate``)."""
    src = path if isinstance(path, PluginSource) else locate(path, base_dir, what=what)
    what, path, attr = src.what, src.path, src.attr
    cls = _class(src)
    if not (callable(getattr(cls, "detect", None)) or callable(getattr(cls, "locate", None))):
        raise UserError(f"{what} = {path!r}: {plugin_file(cls)}: class {attr} is not a localiser (it needs "
                        f"detect(image, predicted) for frames, or locate(t_s, true_poses) for truth mode)")
    for name, params in LOCALISER_OPERATIONS.items():
        if callable(getattr(cls, name, None)):
            problem = _method_problem(cls, name, False, params)
            if problem:
                raise UserError(f"{what} = {path!r}: {plugin_file(cls)}: class {attr}: {problem}")
    return cls


def build_localiser(cls: type, setup: LocaliserSetup, path: str) -> Any:
    """``cls(setup)``, with a construction failure reported as the plug-in's."""
    try:
        return GuardedLocaliser(cls(setup))
    except KeyboardInterrupt:
        raise
    except BaseException as exc:        # SystemExit too: a plug-in does not end the process
        raise PluginError(f"localization.recognizer = {path!r}: {plugin_file(cls)}: class {cls.__name__}: "
                          f"cls(setup) failed ({exception_text(exc)})") from None


def _fix_problem(fix: Any) -> str | None:
    """What makes ``fix`` no :class:`FixLike` the run can send, or None: an integer ``robot_id``
    and finite ``x_m``, ``y_m``, ``theta_rad`` (a NaN or an infinity has no floor pixel)."""
    rid = getattr(fix, "robot_id", None)
    if isinstance(rid, bool) or not isinstance(rid, (int, np.integer)):
        return f"whose robot_id is {_shown(rid)}, not an integer"
    for name in ("x_m", "y_m", "theta_rad"):
        v = getattr(fix, name, None)
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
            return f"whose {name} is {_shown(v)}, not a finite number"
    return None


class GuardedLocaliser:
    """A plug-in localiser as the run calls it: what its ``detect`` or ``locate`` raises (any
    exception but Ctrl-C's) is a :class:`~rain_twin.core.errors.PluginError` naming its class and
    file, which stops the run with its log finished. Every other attribute is the plug-in's."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        if callable(getattr(inner, "detect", None)):
            self.detect = self._detect
        if callable(getattr(inner, "locate", None)):
            self.locate = self._locate

    def __getattr__(self, name: str) -> Any:
        inner = self.__dict__.get("inner")
        if inner is None:
            raise AttributeError(name)
        return getattr(inner, name)

    def _call(self, op: str, *args: Any) -> list:
        try:
            out = getattr(self.inner, op)(*args)
            fixes = list(out) if hasattr(out, "__iter__") else None    # an iterable's items are the plug-in's too
        except KeyboardInterrupt:
            raise
        except BaseException as exc:
            raise PluginError(f"{self._name()}: {op} raised {exception_text(exc)}") from exc
        if fixes is None:
            raise PluginError(f"{self._name()}: {op} returned {_shown(out)}, not a list of fixes")
        for k, fix in enumerate(fixes):
            problem = _fix_problem(fix)
            if problem is not None:
                raise PluginError(f"{self._name()}: {op} returned a fix [{k}] {problem}")
        return fixes

    def _name(self) -> str:
        cls = type(self.inner)
        return f"localiser class {cls.__qualname__} ({plugin_file(cls)})"

    def _detect(self, image: np.ndarray, predicted: Mapping[int, Pose] | None = None) -> list:
        return self._call("detect", image, predicted)

    def _locate(self, t_s: float, true_poses: Mapping[int, Pose]) -> list:
        return self._call("locate", t_s, true_poses)
