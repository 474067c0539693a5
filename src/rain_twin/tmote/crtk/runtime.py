"""Component RunTime Kernel (CRTK): components, interfaces, receptacles, rebinding.

A Python rendering of the CRTK of thesis §3.3.1 (Figs. 3.3-3.6), the component layer
the TMote firmware is written in. Names follow the C so the two read side by side:

- ``DECLARE_INTERFACE(icac, {...})`` -> ``Interface("icac", ("CAC_start", ...))``
- ``DECLARE_COMPONENT`` / ``IMPLEMENT_COMPONENT`` -> a ``Component`` subclass with
  ``provides`` and one method per operation
- ``static void construct(void)`` / ``destroy(void)`` (mandatory) ->
  ``construct(self, crtk)`` / ``destroy(self)`` (mandatory)
- ``static Receptacle rec;`` -> ``rec = Receptacle("icac")``
- ``INVOKE("crtk", crtk, connect("cac", &rec))`` -> ``crtk.connect("cac", rec)``
- ``INVOKE(rec, icac, CAC_start(&command))`` -> ``rec.invoke("CAC_start")`` or
  ``rec.CAC_start()`` (App. A.1.3)

Connecting a receptacle that is already bound rebinds it to the new component
(dynamic rebinding, Fig. 3.6). Every bind, rebind and unbind is recorded as a
``BindEvent`` stamped by the runtime's clock (simulated time, never wall clock) and
logged at INFO.

This module imports only the standard library and knows nothing about robots.
There is no global registry: the caller creates a ``Runtime`` and passes it on.
Single-threaded by design, like Contiki's cooperative processes: no locks.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

__all__ = [
    "BindEvent",
    "Component",
    "ComponentDeclarationError",
    "CrtkError",
    "DuplicateComponentError",
    "Interface",
    "InterfaceNotProvidedError",
    "Receptacle",
    "Runtime",
    "UnboundReceptacleError",
    "UnknownComponentError",
    "UnknownOperationError",
]

logger = logging.getLogger(__name__)


# --------------------------------------------------------------------------- errors


class CrtkError(Exception):
    """Base of every error the CRTK raises."""


class ComponentDeclarationError(CrtkError):
    """A component is ill-declared: no constructor/destructor, bad ``provides``, or an
    operation of a provided interface is not implemented (thesis §3.3.1: constructor and
    destructor are mandatory)."""


class DuplicateComponentError(CrtkError):
    """Two components registered under one name."""


class UnknownComponentError(CrtkError):
    """A component name that is not registered (e.g. ``connect("cac", rec)`` before
    ``cac`` is registered)."""


class InterfaceNotProvidedError(CrtkError):
    """The component connected to does not provide the receptacle's interface."""


class UnboundReceptacleError(CrtkError):
    """A receptacle was invoked before it was connected, or after its component was
    unregistered."""


class UnknownOperationError(CrtkError, AttributeError):
    """An operation that is not in the receptacle's interface. Also an ``AttributeError``
    so attribute-style calls (``rec.op``) behave as Python expects."""


# ------------------------------------------------------------------------ interface


@dataclass(frozen=True)
class Interface:
    """A named list of operation names: ``DECLARE_INTERFACE(name, {...})``.

    Only names are declared: Python has no prototypes to check, and the same interface
    can be implemented differently by several components (§3.3.1, Fig. 3.6).
    """

    name: str
    operations: tuple[str, ...]

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ComponentDeclarationError(
                f"interface name must be an identifier, got {self.name!r}"
            )
        if isinstance(self.operations, str):  # ("op") instead of ("op",)
            raise ComponentDeclarationError(
                f"interface {self.name!r}: operations must be a sequence of names, "
                f"got the string {self.operations!r}"
            )
        ops = tuple(self.operations)
        bad = [op for op in ops if not isinstance(op, str) or not op.isidentifier()]
        if bad:
            raise ComponentDeclarationError(
                f"interface {self.name!r}: operation names must be identifiers, got {bad!r}"
            )
        dupes = sorted({op for op in ops if ops.count(op) > 1})
        if dupes:
            raise ComponentDeclarationError(
                f"interface {self.name!r}: operations declared twice: {dupes}"
            )
        object.__setattr__(self, "operations", ops)

    def __contains__(self, operation: object) -> bool:
        return operation in self.operations


# ------------------------------------------------------------------------ component


class Component:
    """Base of CRTK components: ``DECLARE_COMPONENT`` + ``IMPLEMENT_COMPONENT``.

    A subclass lists the interfaces it offers in ``provides`` and implements each of
    their operations as a method of the same name. ``construct`` and ``destroy`` must
    be defined (§3.3.1: "la definizione del costruttore e del distruttore è
    necessaria"); a class that lacks either fails when it is declared. Pass
    ``abstract=True`` in the class statement for an intermediate base class; its
    concrete subclasses are checked instead.
    """

    provides: ClassVar[tuple[Interface, ...]] = ()

    def __init_subclass__(cls, /, abstract: bool = False, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if not abstract:
            _check_declaration(cls)

    def construct(self, crtk: Runtime) -> None:
        """Called by ``Runtime.register``. Connect receptacles here, as the C does with
        ``INVOKE("crtk", crtk, connect(...))`` in ``construct``; keep ``crtk`` if the
        component rebinds later."""
        raise NotImplementedError  # never reached: declaration check forbids it

    def destroy(self) -> None:
        """Called by ``Runtime.unregister`` and ``Runtime.shutdown``."""
        raise NotImplementedError  # never reached: declaration check forbids it


def _check_declaration(cls: type) -> None:
    """Constructor and destructor defined; ``provides`` a tuple of distinct interfaces."""
    missing = [
        m
        for m in ("construct", "destroy")
        if not callable(getattr(cls, m, None)) or getattr(cls, m) is getattr(Component, m)
    ]
    if missing:
        raise ComponentDeclarationError(
            f"component class {cls.__qualname__} must define {' and '.join(missing)}() "
            "(thesis §3.3.1: constructor and destructor are mandatory)"
        )
    provides = getattr(cls, "provides", ())
    if not isinstance(provides, tuple) or not all(isinstance(i, Interface) for i in provides):
        raise ComponentDeclarationError(
            f"component class {cls.__qualname__}: provides must be a tuple of Interface, "
            f"got {provides!r}"
        )
    names = [i.name for i in provides]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ComponentDeclarationError(
            f"component class {cls.__qualname__} provides interface(s) {dupes} twice"
        )


# ----------------------------------------------------------------------- receptacle


class Receptacle:
    """The link from a user component to an interface it uses (§3.3.1, Fig. 3.4).

    Typed by the interface it uses: ``Receptacle("icac")`` (name only; the operations
    come from the component it is bound to) or ``Receptacle(ICAC)`` (an ``Interface``;
    the bound component's interface of that name must then be equal to it).

    Binding resolves every operation to the component's bound method once, so
    ``invoke`` is one dict lookup and a call. A method fetched by attribute
    (``f = rec.op``) is the current component's: it does not follow a later rebind;
    fetch it each time, as ``INVOKE`` does. Operations whose names clash with the
    attributes below (``invoke``, ``interface``, ``label``, ``bound_to``, ``declared``)
    are reachable through ``invoke`` only.
    """

    __slots__ = ("interface", "declared", "label", "_table", "_target", "_runtime")

    def __init__(self, interface: Interface | str, label: str = "") -> None:
        if isinstance(interface, Interface):
            self.interface: str = interface.name
            self.declared: Interface | None = interface
        elif isinstance(interface, str) and interface.isidentifier():
            self.interface = interface
            self.declared = None
        else:
            raise ComponentDeclarationError(
                f"Receptacle needs an Interface or an interface name, got {interface!r}"
            )
        self.label = label or f"<{self.interface}>"
        self._table: dict[str, Callable[..., Any]] = {}
        self._target: str | None = None
        self._runtime: Runtime | None = None

    @property
    def bound_to(self) -> str | None:
        """Name of the component currently answering, or None if unbound."""
        return self._target

    def invoke(self, operation: str, /, *args: Any, **kwargs: Any) -> Any:
        """Call ``operation`` on the bound component: ``INVOKE(rec, iface, op(args))``."""
        try:
            fn = self._table[operation]
        except KeyError:
            raise self._missing(operation) from None
        return fn(*args, **kwargs)

    def __getattr__(self, name: str) -> Callable[..., Any]:
        # Only reached for names that are not slots/methods, i.e. operations.
        if name.startswith("_"):
            raise AttributeError(name)
        try:
            return self._table[name]
        except KeyError:
            raise self._missing(name) from None

    def _missing(self, operation: str) -> CrtkError:
        known = self.declared.operations if self.declared else None
        if self._target is not None:
            known = tuple(self._table)
        if known is not None and operation not in known:
            where = f"bound to component {self._target!r}" if self._target else "unbound"
            return UnknownOperationError(
                f"operation {operation!r} is not in interface {self.interface!r} "
                f"(operations: {', '.join(known)}); receptacle {self.label} is {where}"
            )
        return UnboundReceptacleError(
            f"receptacle {self.label} (interface {self.interface!r}) is not bound: "
            f"cannot invoke {operation!r}; connect it first with "
            "runtime.connect(component_name, receptacle)"
        )

    def __repr__(self) -> str:
        return f"Receptacle({self.interface!r}, label={self.label!r}, bound_to={self._target!r})"


# -------------------------------------------------------------------------- runtime


@dataclass(frozen=True)
class BindEvent:
    """One change of a receptacle's binding, stamped with the runtime clock."""

    time: float
    kind: Literal["bind", "rebind", "unbind"]
    receptacle: str  # its label
    interface: str
    component: str | None  # now answering; None after an unbind
    previous: str | None  # answered before; None for a first bind


class Runtime:
    """The CRTK registry: ``INVOKE("crtk", crtk, ...)`` is a method call on this.

    ``clock`` stamps bind events; the world passes simulated time in. The default is a
    counter (0, 1, 2, ...) so a runtime on its own is deterministic too.
    """

    def __init__(self, clock: Callable[[], float] | None = None) -> None:
        self._clock: Callable[[], float] = itertools.count().__next__ if clock is None else clock
        self._components: dict[str, Component] = {}  # registration order
        # receptacles bound to each component, as an ordered set (dict keys)
        self._bound: dict[str, dict[Receptacle, None]] = {}
        self.events: list[BindEvent] = []

    # ---- registry

    def register(self, component: Component | Callable[[], Component], name: str) -> Component:
        """Register a component (an instance, or a zero-argument factory or class) under
        ``name`` and call its constructor. Returns the instance.

        Checks, before construction, that the name is free, constructor and destructor
        are defined and every operation of every provided interface is implemented.
        If ``construct`` raises, the component is not registered and any receptacle it
        bound is released.
        """
        if name in self._components:
            raise DuplicateComponentError(
                f"component name {name!r} is already registered "
                f"(by a {type(self._components[name]).__qualname__})"
            )
        instance = component if isinstance(component, Component) else component()
        if not isinstance(instance, Component):
            raise ComponentDeclarationError(
                f"component {name!r}: expected a Component, got {type(instance).__qualname__}"
            )
        _check_declaration(type(instance))
        for iface in instance.provides:
            missing = [op for op in iface.operations if not callable(getattr(instance, op, None))]
            if missing:
                raise ComponentDeclarationError(
                    f"component {name!r} ({type(instance).__qualname__}) provides interface "
                    f"{iface.name!r} but does not implement: {', '.join(missing)}"
                )
        # In the registry before construct, so construct may connect to itself.
        self._components[name] = instance
        self._bound[name] = {}
        try:
            instance.construct(self)
        except BaseException:
            self._drop(name)
            raise
        logger.info("crtk: registered component %r (%s)", name, type(instance).__qualname__)
        return instance

    def unregister(self, name: str) -> None:
        """Call the destructor of ``name`` and remove it. Receptacles bound to it, and the
        receptacles it holds as attributes, become unbound (even if ``destroy`` raises;
        the exception propagates)."""
        instance = self.get(name)
        try:
            instance.destroy()
        finally:
            self._drop(name)
            logger.info("crtk: unregistered component %r", name)

    def shutdown(self) -> None:
        """Unregister every component, last registered first. Every destructor runs even
        if one raises; the first exception is re-raised at the end."""
        first: BaseException | None = None
        for name in reversed(list(self._components)):
            try:
                self.unregister(name)
            except Exception as exc:
                first = first or exc
        if first is not None:
            raise first

    def get(self, name: str) -> Component:
        """The component registered as ``name``."""
        try:
            return self._components[name]
        except KeyError:
            raise UnknownComponentError(self._unknown(name)) from None

    @property
    def names(self) -> tuple[str, ...]:
        """Registered component names, in registration order."""
        return tuple(self._components)

    def __contains__(self, name: object) -> bool:
        return name in self._components

    # ---- binding

    def connect(self, name: str, receptacle: Receptacle) -> None:
        """Bind ``receptacle`` to component ``name``: ``connect("cac", &rec)``.

        If the receptacle is already bound, this rebinds it (Fig. 3.6): from now on
        ``name`` answers its invocations.
        """
        if not isinstance(receptacle, Receptacle):
            raise TypeError(f"connect({name!r}, ...) needs a Receptacle, got {receptacle!r}")
        if receptacle._runtime is not None and receptacle._runtime is not self:
            raise CrtkError(f"receptacle {receptacle.label} is bound in another Runtime")
        instance = self.get(name)
        iface = next((i for i in instance.provides if i.name == receptacle.interface), None)
        if iface is None:
            offered = ", ".join(i.name for i in instance.provides) or "none"
            raise InterfaceNotProvidedError(
                f"component {name!r} does not provide interface {receptacle.interface!r} "
                f"used by receptacle {receptacle.label} (it provides: {offered})"
            )
        if receptacle.declared is not None and receptacle.declared != iface:
            raise InterfaceNotProvidedError(
                f"component {name!r} provides an interface {iface.name!r} with operations "
                f"{iface.operations}, but receptacle {receptacle.label} expects "
                f"{receptacle.declared.operations}"
            )
        previous = receptacle._target
        if previous is not None:
            del self._bound[previous][receptacle]
        receptacle._table = {op: getattr(instance, op) for op in iface.operations}
        receptacle._target = name
        receptacle._runtime = self
        self._bound[name][receptacle] = None
        self._log("bind" if previous is None else "rebind", receptacle, name, previous)

    def disconnect(self, receptacle: Receptacle) -> None:
        """Unbind ``receptacle`` (no-op if it is not bound). ``unregister`` does this for
        receptacles held as attributes of the component; call it for any kept elsewhere."""
        previous = receptacle._target
        if previous is None or receptacle._runtime is not self:
            return
        del self._bound[previous][receptacle]
        self._unbind(receptacle)

    def _drop(self, name: str) -> None:
        instance = self._components.pop(name)
        # Release the component's own receptacles (its instance attributes), so a
        # destroyed component leaves no binding behind; then those bound to it.
        for value in list(getattr(instance, "__dict__", {}).values()):
            if isinstance(value, Receptacle):
                self.disconnect(value)
        for receptacle in self._bound.pop(name):
            self._unbind(receptacle)

    def _unbind(self, receptacle: Receptacle) -> None:
        previous = receptacle._target
        receptacle._table = {}
        receptacle._target = None
        receptacle._runtime = None
        self._log("unbind", receptacle, None, previous)

    def _log(
        self, kind: Literal["bind", "rebind", "unbind"], rec: Receptacle,
        component: str | None, previous: str | None,
    ) -> None:
        event = BindEvent(self._clock(), kind, rec.label, rec.interface, component, previous)
        self.events.append(event)
        logger.info(
            "crtk t=%s %s %s (%s): %s -> %s",
            event.time, kind, rec.label, rec.interface, previous, component,
        )

    def _unknown(self, name: str) -> str:
        known = ", ".join(map(repr, self._components)) or "none"
        return f"no component named {name!r} is registered (registered: {known})"

    def __repr__(self) -> str:
        return f"Runtime(components={list(self._components)})"
