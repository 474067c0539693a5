"""The package's import order, over every module: each part sees only the parts below it, the way
each part of the lab sees only what its real counterpart could (a PSoC program sees bytes on
its bus, the visual server sees images). Every import counts, including those inside functions.
The order, bottom to top, and why the tree is laid out so: docs/design/layout.md."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[2] / "src" / "rain_twin"

#: bottom to top; a part may import itself and any part before it, never one after it
ORDER = (
    "core",       # the shared vocabulary: errors, MJCF names, unit conversions, geometry, byte formats
    "sim",        # simulated time: the scheduler, timers, the lab's clocks, Contiki's process model
    "psoc",       # the PSoC programs (A.2.1-A.2.3)
    "tmote",      # the TMote programs (A.1.1-A.1.3) and CRTK; they talk to the PSoCs over I2C in bytes,
                  # and read a PSoC program's constants only (escape.py: the IR sensors' facings, as
                  # a C header shared by both would give them)
    "plugins",    # what a user's COAC or localiser sees
    "hardware",   # the hardware models: buses, motors, IR, radio, the TMote's CPU, the webcam
    "world",      # the world's physics: the MJCF assembly and its lights
    "vision",     # the visual server: markers, calibration, recognition, the robot database
    "scenario",   # the scenario schema and the built-in scenarios
    "engine",     # the twin: stepping, the task, sensing, the robot assembly
    "runlog",     # logging: the MCAP writer, the recorders, recovery, the live view
    "analysis",   # reading a log: outcome rules, metrics, summary, plots, validation, renders
    "apps",       # the CLI, the runner, sweeps, the envs, the reference GRP
)

#: modules at the package's root, by the part they belong to: the public re-exports sit at their
#: target's rank, the package's own __init__ at the top
ROOT_MODULES = {"__init__": "apps", "protocol": "core", "envs": "apps", "plugins": "plugins"}

#: outside libraries a part must not import (the firmware and the server know no simulator)
BANNED = {
    "core": {"mujoco", "dm_control", "cv2"},
    "sim": {"mujoco", "dm_control", "cv2"},
    "psoc": {"mujoco", "dm_control", "cv2"},
    "tmote": {"mujoco", "dm_control", "cv2"},
    "plugins": {"mujoco", "dm_control", "cv2"},
    "hardware": {"dm_control"},
    "vision": {"mujoco", "dm_control"},
}

def _part(path: Path) -> str:
    rel = path.relative_to(PKG)
    if len(rel.parts) == 1:
        return ROOT_MODULES[rel.stem]
    top = rel.parts[0]
    return "tmote" if top == "firmware" else top        # firmware/: the public path of tmote.coac


def _target_part(mod: str) -> str | None:
    parts = mod.split(".")
    if parts[0] != "rain_twin" or len(parts) == 1:
        return None
    if (PKG / f"{parts[1]}.py").is_file():
        return ROOT_MODULES[parts[1]]
    return "tmote" if parts[1] == "firmware" else parts[1]


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            base = PKG.joinpath(*node.module.split(".")[1:])
            subs = [f"{node.module}.{a.name}" for a in node.names
                    if node.module.split(".")[0] == "rain_twin"
                    and ((base / a.name).with_suffix(".py").is_file() or (base / a.name).is_dir())]
            # ``from pkg import submodule``: an import of the submodule, not of pkg/__init__'s names
            out += [(node.lineno, m) for m in subs] if len(subs) == len(node.names) else [(node.lineno, node.module)]
        elif isinstance(node, ast.ImportFrom) and node.level:
            out.append((node.lineno, f".{node.module or ''}"))
    return out


MODULES = sorted(PKG.rglob("*.py"))


def test_every_module_has_a_part():
    parts = {_part(p) for p in MODULES}
    assert parts <= set(ORDER), parts - set(ORDER)
    assert {p.name for p in PKG.iterdir() if p.is_dir() and not p.name.startswith("__")} \
        <= set(ORDER) | {"firmware", "models"}


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PKG)))
def test_imports_run_downwards(path):
    part = _part(path)
    rank = ORDER.index(part)
    bad = []
    for line, mod in _imports(path):
        if mod.startswith("."):
            bad.append(f"line {line}: relative import {mod} (write the absolute path)")
            continue
        if mod.split(".")[0] in BANNED.get(part, ()):
            bad.append(f"line {line}: {mod}")
        target = _target_part(mod)
        if target is None or target == part:
            continue
        if ORDER.index(target) > rank:
            bad.append(f"line {line}: {mod} ({target})")
    assert not bad, f"{path.relative_to(PKG)} ({part}) may import only {list(ORDER[:rank])}: {bad}"


def _module_graph() -> dict[str, set[str]]:
    def name(p: Path) -> str:
        rel = p.relative_to(PKG.parent).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        return ".".join(parts)
    known = {name(p): p for p in MODULES}
    graph = {}
    for mod, path in known.items():
        deps = set()
        for _, imp in _imports(path):
            while imp and imp not in known:
                imp = imp.rpartition(".")[0]
            if imp and imp != mod:
                deps.add(imp)
        graph[mod] = deps
    return graph


def test_no_import_cycles():
    """Within a part too: no module imports one that (through any chain) imports it back. A
    package's __init__ counts as importing what it imports."""
    graph = _module_graph()
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_the_engine_imports_no_recorder_and_no_analysis():
    """Observers are passed into the engine (runlog.recorders.Twin passes the MCAP and media
    recorders); the engine's thresholds are its own (engine.task, engine.sensing), which the
    analysis reads."""
    for path in (PKG / "engine").rglob("*.py"):
        for line, mod in _imports(path):
            assert not mod.startswith(("rain_twin.runlog", "rain_twin.analysis", "rain_twin.apps")), \
                f"{path.relative_to(PKG)} line {line}: {mod}"


def test_the_firmware_keeps_its_own_copies_of_the_sensor_and_adc_constants():
    """PSoC_APF's #defines (A.2.2) and the hardware's physics are separate on purpose; where they
    describe the same part (the DELSIG11 ADC and its reference), they agree."""
    from rain_twin.hardware import ir
    from rain_twin.psoc import psoc_apf

    assert ir.ADC_VREF_V == psoc_apf.VREF
    assert (ir.ADC_MIN_CODE, ir.ADC_MAX_CODE) == (psoc_apf.ADC_MIN, psoc_apf.ADC_MAX)
    assert ir.adc_counts(ir.V_PEAK) == round(ir.V_PEAK / psoc_apf.VREF * 1024) or \
        abs(psoc_apf.adc_to_volts(ir.adc_counts(ir.V_PEAK)) - ir.V_PEAK) < 2 * psoc_apf.VREF / 1024


def test_the_public_paths_are_the_same_objects():
    """The paths docs/api.md and docs/envs.md give plug-in authors keep working after the move."""
    import rain_twin
    import rain_twin.envs
    import rain_twin.firmware.coac
    import rain_twin.protocol
    from rain_twin import engine
    from rain_twin.apps import envs
    from rain_twin.core import protocol
    from rain_twin.runlog import recorders
    from rain_twin.tmote import coac

    assert rain_twin.firmware.coac.CoacBase is coac.CoacBase
    assert rain_twin.protocol.State is protocol.State and rain_twin.protocol.ApfReply is protocol.ApfReply
    assert rain_twin.envs.RainTwinEnv is envs.RainTwinEnv
    assert rain_twin.Twin is recorders.Twin and issubclass(rain_twin.Twin, engine.Twin)
    assert rain_twin.TwinObserver is engine.TwinObserver
