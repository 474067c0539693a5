"""Tests of the CRTK (thesis §3.3.1, Figs. 3.3-3.6; main process of App. A.1.3)."""

from __future__ import annotations

import ast
import logging
from pathlib import Path

import pytest

import rain_twin.tmote.crtk as crtk_pkg
from rain_twin.tmote.crtk import (
    BindEvent,
    Component,
    ComponentDeclarationError,
    CrtkError,
    DuplicateComponentError,
    Interface,
    InterfaceNotProvidedError,
    Receptacle,
    Runtime,
    UnboundReceptacleError,
    UnknownComponentError,
    UnknownOperationError,
)

ICAC = Interface("icac", ("CAC_initParam", "CAC_robotIdentification", "CAC_start"))
IMOTOR = Interface("imotor", ("commandToMotor",))

# Every construct/destroy appends here, so order tests see the real sequence.
Journal = list[str]


class Cac(Component):
    """Stands in for the COAC component: answers through ``icac``."""

    provides = (ICAC,)

    def __init__(self, journal: Journal, robot_id: int = 1, command: int = 0x11) -> None:
        self.journal = journal
        self.robot_id = robot_id
        self.command = command
        self.params: tuple[int, int] | None = None

    def construct(self, crtk: Runtime) -> None:
        self.journal.append("construct cac")

    def destroy(self) -> None:
        self.journal.append("destroy cac")

    def CAC_initParam(self, bot: int, n: int) -> None:
        self.params = (bot, n)

    def CAC_robotIdentification(self) -> int:
        return self.robot_id

    def CAC_start(self) -> int:
        return self.command


class Motor(Component):
    provides = (IMOTOR,)

    def __init__(self, journal: Journal, gain: float = 1.0) -> None:
        self.journal = journal
        self.gain = gain

    def construct(self, crtk: Runtime) -> None:
        self.journal.append("construct motor")

    def destroy(self) -> None:
        self.journal.append("destroy motor")

    def commandToMotor(self, command: int) -> float:
        return command * self.gain


class Pudp(Component):
    """The main process of App. A.1.3: connects ``rec`` to cac and ``rec1`` to motor in
    its constructor, and invokes through them."""

    def __init__(self, journal: Journal) -> None:
        self.journal = journal
        self.rec = Receptacle(ICAC, label="pudp.rec")
        self.rec1 = Receptacle("imotor", label="pudp.rec1")

    def construct(self, crtk: Runtime) -> None:
        self.journal.append("construct pudp")
        crtk.connect("cac", self.rec)  # INVOKE("crtk",crtk,connect("cac",&rec));
        crtk.connect("motor", self.rec1)  # INVOKE("crtk",crtk,connect("motor",&rec1));
        self.rec.invoke("CAC_initParam", 0x01, 8)

    def destroy(self) -> None:
        self.journal.append("destroy pudp")

    def step(self) -> float:
        command = self.rec.invoke("CAC_start")
        return self.rec1.invoke("commandToMotor", command)


class Clock:
    """A settable simulated clock."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def journal() -> Journal:
    return []


@pytest.fixture
def lab(journal: Journal) -> tuple[Runtime, Pudp, Cac, Motor]:
    rt = Runtime()
    cac = rt.register(Cac(journal), "cac")
    motor = rt.register(Motor(journal, gain=2.0), "motor")
    pudp = rt.register(lambda: Pudp(journal), "pudp")
    assert isinstance(cac, Cac) and isinstance(motor, Motor) and isinstance(pudp, Pudp)
    return rt, pudp, cac, motor


# ------------------------------------------------------------------ bind and invoke


def test_register_constructs_and_connect_binds(lab, journal) -> None:
    rt, pudp, cac, _ = lab
    assert journal == ["construct cac", "construct motor", "construct pudp"]
    assert rt.names == ("cac", "motor", "pudp")
    assert pudp.rec.bound_to == "cac" and pudp.rec1.bound_to == "motor"
    assert cac.params == (0x01, 8)  # the invoke made inside construct reached cac
    assert [(e.kind, e.receptacle, e.component) for e in rt.events] == [
        ("bind", "pudp.rec", "cac"),
        ("bind", "pudp.rec1", "motor"),
    ]


def test_invoke_returns_the_component_result(lab) -> None:
    _, pudp, cac, _ = lab
    cac.command = 21
    assert pudp.step() == 42.0  # CAC_start -> 21, commandToMotor(21) * gain 2


def test_attribute_style_call_is_the_same_as_invoke(lab) -> None:
    _, pudp, cac, _ = lab
    cac.robot_id = 7
    assert pudp.rec.CAC_robotIdentification() == 7
    assert pudp.rec.invoke("CAC_robotIdentification") == 7


def test_register_accepts_a_class_as_factory() -> None:
    class Plain(Component):
        provides = (IMOTOR,)

        def construct(self, crtk: Runtime) -> None:
            self.crtk = crtk

        def destroy(self) -> None:
            pass

        def commandToMotor(self, command: int) -> int:
            return -command

    rt = Runtime()
    inst = rt.register(Plain, "m")
    assert isinstance(inst, Plain) and inst.crtk is rt and rt.get("m") is inst
    rec = Receptacle(IMOTOR)
    rt.connect("m", rec)
    assert rec.commandToMotor(3) == -3


# ------------------------------------------------------------ rebinding (Fig. 3.6)


class _LabelledMotor(Component):
    """Components B and C of Fig. 3.6: the same motor, told apart by what they answer."""

    provides = (IMOTOR,)
    label = ""

    def construct(self, crtk: Runtime) -> None:
        pass

    def destroy(self) -> None:
        pass

    def commandToMotor(self, command: int) -> str:
        return f"{self.label} {command}"


class Fast(_LabelledMotor):
    label = "fast"


class Careful(_LabelledMotor):
    label = "careful"


class Chooser(Component):
    """Component A of Fig. 3.6: rebinds its receptacle to B or C on a condition."""

    def __init__(self) -> None:
        self.rec_A = Receptacle("imotor", label="A.rec_A")

    def construct(self, crtk: Runtime) -> None:
        self.crtk = crtk
        crtk.connect("component_B", self.rec_A)

    def destroy(self) -> None:
        pass

    def act(self, obstacle_near: bool, command: int) -> str:
        self.crtk.connect("component_C" if obstacle_near else "component_B", self.rec_A)
        return self.rec_A.invoke("commandToMotor", command)


def test_rebind_changes_who_answers_and_is_logged_with_clock_time(caplog) -> None:
    clock = Clock()
    rt = Runtime(clock=clock)
    rt.register(Fast(), "component_B")
    rt.register(Careful(), "component_C")
    clock.t = 0.5
    a = rt.register(Chooser(), "component_A")
    assert a.rec_A.invoke("commandToMotor", 3) == "fast 3"

    clock.t = 1.25
    with caplog.at_level(logging.INFO, logger="rain_twin.tmote.crtk"):
        assert a.act(obstacle_near=True, command=4) == "careful 4"
    # the same receptacle object; attribute style follows the rebind too
    assert a.rec_A.bound_to == "component_C"
    assert a.rec_A.commandToMotor(5) == "careful 5"

    clock.t = 2.0
    assert a.act(obstacle_near=False, command=6) == "fast 6"

    assert rt.events == [
        BindEvent(0.5, "bind", "A.rec_A", "imotor", "component_B", None),
        BindEvent(1.25, "rebind", "A.rec_A", "imotor", "component_C", "component_B"),
        BindEvent(2.0, "rebind", "A.rec_A", "imotor", "component_B", "component_C"),
    ]
    rebinds = [r for r in caplog.records if "rebind" in r.getMessage()]
    assert len(rebinds) == 1 and rebinds[0].levelno == logging.INFO
    assert "component_B -> component_C" in rebinds[0].getMessage()
    assert "t=1.25" in rebinds[0].getMessage()


def test_default_clock_is_a_counter() -> None:
    rt = Runtime()
    rt.register(Fast(), "b")
    rt.register(Careful(), "c")
    rec = Receptacle("imotor")
    for name in ("b", "c", "b"):
        rt.connect(name, rec)
    assert [e.time for e in rt.events] == [0, 1, 2]


def test_rebind_moves_tracking_so_unregistering_the_old_target_leaves_it_bound() -> None:
    rt = Runtime()
    rt.register(Fast(), "b")
    rt.register(Careful(), "c")
    rec = Receptacle("imotor")
    rt.connect("b", rec)
    rt.connect("c", rec)
    rt.unregister("b")
    assert rec.bound_to == "c" and rec.invoke("commandToMotor", 1) == "careful 1"


# -------------------------------------------------------------------------- errors


def test_invoking_an_unbound_receptacle_names_interface_and_operation() -> None:
    rec = Receptacle("icac", label="pudp.rec")
    with pytest.raises(UnboundReceptacleError, match=r"pudp\.rec.*'icac'.*'CAC_start'"):
        rec.invoke("CAC_start")
    with pytest.raises(UnboundReceptacleError):
        rec.CAC_start()


def test_connect_to_unregistered_name_lists_what_is_registered(lab) -> None:
    rt, *_ = lab
    with pytest.raises(UnknownComponentError, match=r"'camera'.*'cac', 'motor', 'pudp'"):
        rt.connect("camera", Receptacle("icac"))
    with pytest.raises(UnknownComponentError, match="'camera'"):
        rt.unregister("camera")


def test_registering_in_wrong_order_fails_in_constructor(journal) -> None:
    rt = Runtime()
    rt.register(Cac(journal), "cac")
    with pytest.raises(UnknownComponentError, match="'motor'"):
        rt.register(Pudp(journal), "pudp")  # motor not there yet
    assert "pudp" not in rt and rt.names == ("cac",)
    # the receptacle it had bound during the failed construct was released
    assert [(e.kind, e.receptacle, e.previous) for e in rt.events[-2:]] == [
        ("bind", "pudp.rec", None),
        ("unbind", "pudp.rec", "cac"),
    ]


def test_connect_to_component_without_the_interface(lab) -> None:
    rt, *_ = lab
    with pytest.raises(InterfaceNotProvidedError, match=r"'motor'.*'icac'.*provides: imotor"):
        rt.connect("motor", Receptacle("icac"))


def test_connect_with_a_different_interface_of_the_same_name(lab) -> None:
    rt, *_ = lab
    other = Interface("icac", ("CAC_start",))
    with pytest.raises(InterfaceNotProvidedError, match="'cac'"):
        rt.connect("cac", Receptacle(other))


def test_invoking_an_operation_not_in_the_interface(lab) -> None:
    _, pudp, *_ = lab
    with pytest.raises(UnknownOperationError, match=r"'CAC_stop'.*'icac'.*'cac'"):
        pudp.rec.invoke("CAC_stop")
    with pytest.raises(UnknownOperationError):
        pudp.rec1.CAC_start()  # a real method of cac, but not in imotor
    assert not hasattr(pudp.rec, "CAC_stop")  # it is an AttributeError too
    # known before binding when the receptacle is typed by an Interface object
    with pytest.raises(UnknownOperationError, match="'CAC_stop'"):
        Receptacle(ICAC).invoke("CAC_stop")


def test_only_interface_operations_are_reachable() -> None:
    class Two(Component):
        provides = (ICAC, IMOTOR)

        def construct(self, crtk: Runtime) -> None:
            pass

        def destroy(self) -> None:
            pass

        def CAC_initParam(self, bot: int, n: int) -> None:
            pass

        def CAC_robotIdentification(self) -> int:
            return 3

        def CAC_start(self) -> int:
            return 9

        def commandToMotor(self, command: int) -> int:
            return command

    rt = Runtime()
    rt.register(Two(), "two")
    rec = Receptacle("imotor")
    rt.connect("two", rec)
    assert rec.commandToMotor(4) == 4
    with pytest.raises(UnknownOperationError):
        rec.invoke("CAC_start")


@pytest.mark.parametrize("missing", ["construct", "destroy"])
def test_missing_constructor_or_destructor_fails_at_declaration(missing: str) -> None:
    body = {
        "construct": lambda self, crtk: None,
        "destroy": lambda self: None,
    }
    del body[missing]
    with pytest.raises(ComponentDeclarationError, match=rf"Broken must define {missing}\(\)"):
        type("Broken", (Component,), body)


def test_abstract_base_is_checked_at_registration() -> None:
    class Base(Component, abstract=True):
        pass

    with pytest.raises(ComponentDeclarationError, match="construct and destroy"):
        Runtime().register(Base(), "base")


def test_unimplemented_operation_fails_at_registration(journal) -> None:
    class HalfCac(Component):
        provides = (ICAC,)

        def construct(self, crtk: Runtime) -> None:
            journal.append("construct half")

        def destroy(self) -> None:
            pass

        def CAC_start(self) -> int:
            return 0

    rt = Runtime()
    with pytest.raises(
        ComponentDeclarationError,
        match=r"'half'.*'icac'.*CAC_initParam, CAC_robotIdentification",
    ):
        rt.register(HalfCac(), "half")
    assert journal == [] and "half" not in rt  # not constructed, not registered


def test_bad_provides_and_bad_interfaces() -> None:
    with pytest.raises(ComponentDeclarationError, match="tuple of Interface"):
        type("P", (Component,), {"provides": ("icac",), "construct": lambda s, c: None,
                                 "destroy": lambda s: None})
    with pytest.raises(ComponentDeclarationError, match="declared twice"):
        Interface("i", ("a", "a"))
    with pytest.raises(ComponentDeclarationError, match="string"):
        Interface("i", "abc")  # type: ignore[arg-type]
    with pytest.raises(ComponentDeclarationError, match="identifiers"):
        Interface("i", ("not a name",))
    with pytest.raises(ComponentDeclarationError):
        Receptacle("")
    assert Interface("i", ["a", "b"]).operations == ("a", "b")  # type: ignore[arg-type]


def test_registering_two_components_under_one_name(lab, journal) -> None:
    rt, _, cac, _ = lab
    with pytest.raises(DuplicateComponentError, match=r"'cac'.*Cac"):
        rt.register(Cac(journal), "cac")
    assert rt.get("cac") is cac
    assert journal.count("construct cac") == 1


def test_register_rejects_non_components() -> None:
    with pytest.raises(ComponentDeclarationError, match="'x'.*expected a Component"):
        Runtime().register(lambda: object(), "x")  # type: ignore[arg-type,return-value]


def test_all_errors_share_one_base() -> None:
    for exc in (ComponentDeclarationError, DuplicateComponentError, UnknownComponentError,
                InterfaceNotProvidedError, UnboundReceptacleError, UnknownOperationError):
        assert issubclass(exc, CrtkError)


# --------------------------------------------------------- unregister and shutdown


def test_unregister_destroys_and_unbinds(lab, journal) -> None:
    rt, pudp, *_ = lab
    rt.unregister("cac")
    assert journal[-1] == "destroy cac" and "cac" not in rt
    assert pudp.rec.bound_to is None
    assert rt.events[-1].kind == "unbind" and rt.events[-1].previous == "cac"
    with pytest.raises(UnboundReceptacleError, match="'CAC_start'"):
        pudp.step()
    assert pudp.rec1.commandToMotor(2) == 4.0  # the other binding is untouched


def test_unregister_releases_the_components_own_receptacles(lab) -> None:
    rt, pudp, *_ = lab
    rt.unregister("pudp")
    assert pudp.rec.bound_to is None and pudp.rec1.bound_to is None
    assert [(e.kind, e.receptacle) for e in rt.events[-2:]] == [
        ("unbind", "pudp.rec"),
        ("unbind", "pudp.rec1"),
    ]
    # unregistering cac afterwards has no dead receptacle left to unbind
    n = len(rt.events)
    rt.unregister("cac")
    assert len(rt.events) == n


def test_unregister_unbinds_even_if_destroy_raises() -> None:
    class Bad(Fast):
        def destroy(self) -> None:
            raise RuntimeError("boom")

    rt = Runtime()
    rt.register(Bad(), "bad")
    rec = Receptacle("imotor")
    rt.connect("bad", rec)
    with pytest.raises(RuntimeError, match="boom"):
        rt.unregister("bad")
    assert "bad" not in rt and rec.bound_to is None


def test_shutdown_destroys_in_reverse_registration_order(lab, journal) -> None:
    rt, pudp, *_ = lab
    journal.clear()
    rt.shutdown()
    assert journal == ["destroy pudp", "destroy motor", "destroy cac"]
    assert rt.names == ()
    assert pudp.rec.bound_to is None and pudp.rec1.bound_to is None


def test_shutdown_runs_every_destructor_then_reraises(journal) -> None:
    class Bad(Fast):
        def destroy(self) -> None:
            journal.append("destroy bad")
            raise RuntimeError("boom")

    rt = Runtime()
    rt.register(Cac(journal), "cac")
    rt.register(Bad(), "bad")
    rt.register(Motor(journal), "motor")
    with pytest.raises(RuntimeError, match="boom"):
        rt.shutdown()
    assert journal[-3:] == ["destroy motor", "destroy bad", "destroy cac"]
    assert rt.names == ()


def test_disconnect_unbinds_and_is_logged(lab) -> None:
    rt, pudp, *_ = lab
    rt.disconnect(pudp.rec1)
    assert pudp.rec1.bound_to is None
    assert rt.events[-1] == BindEvent(2, "unbind", "pudp.rec1", "imotor", None, "motor")
    rt.disconnect(pudp.rec1)  # already unbound: nothing happens
    assert len(rt.events) == 3


def test_receptacle_cannot_be_bound_in_two_runtimes(lab) -> None:
    _, pudp, *_ = lab
    other = Runtime()
    other.register(Fast(), "b")
    with pytest.raises(CrtkError, match="another Runtime"):
        other.connect("b", pudp.rec1)


# ------------------------------------------------------------------ independence


def test_crtk_imports_only_the_standard_library() -> None:
    import sys

    pkg_dir = Path(crtk_pkg.__file__).parent
    for path in pkg_dir.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                roots = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                if (node.module or "").startswith("rain_twin.tmote.crtk"):
                    continue                    # the package's own modules
                roots = [(node.module or "").split(".")[0]]
            else:
                continue
            for root in roots:
                assert root in sys.stdlib_module_names or root == "__future__", (path, root)
