"""The import contract of docs/design/layout.md, over the whole package: each part sees only what its
real counterpart could see. Every import counts, including those inside functions."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "src" / "rain_twin"

# part -> the project parts it may import (itself always), and the outside libraries it must not
ALLOWED: dict[str, tuple[set[str], set[str]]] = {
    # the bottom layer: simulated time, Contiki processes, timers
    "sim": (set(), {"mujoco", "dm_control", "cv2"}),
    # the component runtime knows nothing about robots
    "crtk": (set(), {"mujoco", "dm_control", "cv2"}),
    "errors": (set(), {"mujoco", "dm_control", "cv2"}),
    "names": (set(), {"mujoco", "dm_control", "cv2"}),
    "units": ({"errors"}, {"mujoco", "dm_control", "cv2"}),
    "protocol": ({"errors", "units"}, {"mujoco", "dm_control", "cv2"}),
    # a PSoC or TMote program sees bytes on its buses, its timers and its registers
    "firmware": ({"sim", "crtk", "protocol", "units", "errors"}, {"mujoco", "dm_control", "cv2"}),
    # the visual server sees images and its calibration, and speaks datagrams
    "vision": ({"protocol", "units", "names", "errors"}, {"mujoco", "dm_control"}),
    # the hardware models join firmware to physics through registers and buses, importing neither
    "hardware": ({"sim", "protocol", "units", "names", "errors"}, {"dm_control", "cv2"}),
    # plug-in interfaces: what a user's COAC or localiser sees
    "plugins": ({"errors", "crtk", "firmware"}, {"mujoco", "dm_control", "cv2"}),
}


def _part(path: Path) -> str:
    rel = path.relative_to(PKG)
    return rel.parts[0].removesuffix(".py")


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
            if node.module == "rain_twin":
                out += [(node.lineno, f"rain_twin.{a.name}") for a in node.names]
    return out


MODULES = sorted(PKG.rglob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PKG)))
def test_imports_run_downwards(path):
    part = _part(path)
    if part not in ALLOWED:
        return                      # world, engine, run, analysis, cli ...: the top may import anything
    parts, banned_libs = ALLOWED[part]
    bad = []
    for line, mod in _imports(path):
        top = mod.split(".")[0]
        if top in banned_libs:
            bad.append(f"line {line}: {mod}")
        if top == "rain_twin" and "." in mod:
            target = mod.split(".")[1]
            if target != part and target not in parts:
                bad.append(f"line {line}: {mod}")
    assert not bad, f"{path.relative_to(PKG)} ({part}) may import only {sorted(parts)}: {bad}"


def test_the_firmware_keeps_its_own_copies_of_the_sensor_and_adc_constants():
    """PSoC_APF's #defines (A.2.2) and the hardware's physics are separate on purpose; where they
    describe the same part (the DELSIG11 ADC and its reference), they agree."""
    from rain_twin.psoc import psoc_apf
    from rain_twin.hardware import ir

    assert ir.ADC_VREF_V == psoc_apf.VREF
    assert (ir.ADC_MIN_CODE, ir.ADC_MAX_CODE) == (psoc_apf.ADC_MIN, psoc_apf.ADC_MAX)
    assert ir.adc_counts(ir.V_PEAK) == round(ir.V_PEAK / psoc_apf.VREF * 1024) or \
        abs(psoc_apf.adc_to_volts(ir.adc_counts(ir.V_PEAK)) - ir.V_PEAK) < 2 * psoc_apf.VREF / 1024
