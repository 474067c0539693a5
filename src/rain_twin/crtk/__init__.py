"""CRTK, the Component RunTime Kernel of thesis §3.3.1: components, interfaces,
receptacles and dynamic rebinding. Stdlib only; knows nothing about robots."""

from .runtime import (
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
