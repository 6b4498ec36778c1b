"""The registry of part types: what a scenario's ``controller.type``, ``sensors.type``,
``plant.type`` and ``field.type`` may name (docs/extending.md).

A part type is a name, a pydantic config model (the scenario section's schema: it is
validated with ``extra="forbid"`` and a did-you-mean hint like a built-in section) and
a builder ``build(scenario, context) -> part``, with the capabilities the rest of the
house asks of it (``passive``, ``paced``, ``traced``, ``modulable``) instead of branching on the
type's name. The built-in types register themselves through the same functions
(:mod:`pvfc.scenarios.schema`); a part from outside the package is one module and one
call::

    import pvfc
    pvfc.register_controller("my_pd", MyPDSpec, build_my_pd, passive=False)

Registration is explicit: ``import pvfc`` registers the built-ins only. A module can be
named instead of imported by hand: ``PVFC_PLUGINS=my_parts,other_parts`` (the CLI, the
batch's worker processes and :func:`pvfc.load_scenario` import them before the first
scenario is read), or an entry point of the group ``pvfc.parts`` in the installed
package's metadata (``[project.entry-points."pvfc.parts"] my = "my_parts"``: a module,
imported, or a callable, called with no argument).

This module imports nothing of pvfc: the schema (which turns the registered configs
into its discriminated unions) subscribes to changes (:meth:`Registry.subscribe`).
"""

from __future__ import annotations

import importlib
import os
import typing
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from typing import Literal

from pydantic import BaseModel

__all__ = [
    "ENTRY_POINTS",
    "KINDS",
    "PARTS",
    "PLUGINS_ENV",
    "PartType",
    "Registry",
    "load_plugins",
    "register_controller",
    "register_plant",
    "register_reference",
    "register_sensor",
]

#: part kind → the scenario section whose ``type`` names it
KINDS = {"controller": "controller", "sensors": "sensors", "plant": "plant", "reference": "field"}
#: environment variable: comma-separated modules imported before the first scenario is read
PLUGINS_ENV = "PVFC_PLUGINS"
#: entry-point group of installed packages' part modules
ENTRY_POINTS = "pvfc.parts"


@dataclass(frozen=True)
class PartType:
    """One registered type of a part.

    Attributes
    ----------
    kind : str
        ``"controller"``, ``"sensors"``, ``"plant"`` or ``"reference"`` (:data:`KINDS`).
    name : str
        The ``type`` a scenario's section gives.
    config : type
        The section's pydantic model; its ``type`` field is ``Literal[name, …]``.
    build : callable or str
        ``build(scenario, context) -> part`` (a reference's: ``build(spec) -> field``;
        the context: :func:`pvfc.scenarios.build.build`), or ``"module:function"``,
        imported on the first build (the built-ins': the schema loads without the
        builders' JAX).
    passive : bool
        (controllers) The law keeps the closed loop passive with respect to its virtual
        energy: the energy warnings apply, the analysis accepts it.
    paced : bool
        (controllers) The law drives a reference with its own coordinates (the
        pseudo-time of a self-paced path).
    per_robot : bool
        (controllers) Each robot runs the per-robot PVFC step of
        :mod:`pvfc.control.decentralized` (its flywheel state and gains) on its own
        signals: the ``schedule:`` section changes those gains per robot and
        ``network.split`` cuts the period between the robots and the plant.
    traced : bool
        (plants) The plant is a JAX function of its parameters inside the compiled
        loop: the robots, payload and initial state are traced (scenarios differing in
        them share a program) and the log can be streamed from the loop. ``False``
        (an engine driven period by period, a model compiled in): they are structure.
    modulable : bool
        (references) The obstacle field may wrap it (``field.type: obstacles``).
    part : callable, str or None
        (references) ``part(scenario, field, orientation) -> Reference``: the whole
        task part (:class:`pvfc.parts.Reference`) of a scenario whose ``field`` is this
        type, given the field :attr:`build` made and the orientation reference's name
        (or ``"module:function"``). ``None``: pvfc's own task around the field
        (:func:`pvfc.scenarios.build.build_reference`).
    """

    kind: str
    name: str
    config: type
    build: Callable | str
    passive: bool = False
    paced: bool = False
    per_robot: bool = False
    traced: bool = False
    modulable: bool = False
    part: Callable | str | None = None

    def builder(self) -> Callable:
        """The builder, imported first when it was registered as ``"module:function"``.

        Returns
        -------
        callable
            ``build(scenario, context) -> part``.
        """
        return _resolve(self.build)

    def part_builder(self) -> Callable | None:
        """(references) The whole task part's builder :attr:`part` (imported first
        when given as ``"module:function"``), or ``None``.

        Returns
        -------
        callable or None
            ``part(scenario, field, orientation) -> Reference``.
        """
        return None if self.part is None else _resolve(self.part)


def _resolve(fn: Callable | str) -> Callable:
    """``fn``, or the function a ``"module:function"`` string names (imported)."""
    if callable(fn):
        return fn
    module, _, name = fn.partition(":")
    return getattr(importlib.import_module(module), name)


def _type_names(config: type) -> tuple:
    """The values of ``config``'s ``type: Literal[...]`` field (``()`` without one)."""
    f = config.model_fields.get("type")
    if f is None or typing.get_origin(f.annotation) is not Literal:
        return ()
    return typing.get_args(f.annotation)


class Registry:
    """Registered part types by kind, in registration order (one instance: :data:`PARTS`).

    The only state of the house that is not a cache: what the user registered. A
    listener (the schema) is told of each change and may refuse it by raising before it
    changes anything of its own; the registration is then undone.
    """

    def __init__(self) -> None:
        self._types: dict[str, dict[str, PartType]] = {k: {} for k in KINDS}
        self._listeners: list[Callable[[PartType], None]] = []
        self._plugins_loaded = False

    def register(self, part: PartType, *, replace: bool = False) -> PartType:
        """Add a part type.

        Parameters
        ----------
        part : PartType
            What to register.
        replace : bool
            Allow a name registered before to be replaced (else an error).

        Returns
        -------
        PartType

        Raises
        ------
        ValueError
            An unknown kind, a name registered already, a config whose ``type`` field
            is not ``Literal`` of the name.
        TypeError
            A config that is not a pydantic model, a builder that is neither callable
            nor ``"module:function"``, or a config a listener refuses (the schema: not
            a subclass of the section's base model).
        """
        if part.kind not in KINDS:
            raise ValueError(f"unknown part kind {part.kind!r}; kinds: {', '.join(KINDS)}")
        if not (isinstance(part.name, str) and part.name.isidentifier()):
            raise ValueError(f"a {part.kind} type's name must be an identifier, got {part.name!r}")
        if not (isinstance(part.config, type) and issubclass(part.config, BaseModel)):
            raise TypeError(f"{part.kind} {part.name!r}: config must be a pydantic model class")
        if part.name not in _type_names(part.config):
            raise ValueError(
                f"{part.kind} {part.name!r}: {part.config.__name__} needs a field "
                f"type: Literal[{part.name!r}] = {part.name!r} (the section's discriminator)"
            )
        for what, fn in (("build", part.build), ("part", part.part)):
            if what == "part" and fn is None:
                continue
            if not (callable(fn) or (isinstance(fn, str) and ":" in fn)):
                raise TypeError(
                    f"{part.kind} {part.name!r}: {what} must be callable or 'module:function'"
                )
        if part.part is not None and part.kind != "reference":
            raise TypeError(f"{part.kind} {part.name!r}: only a reference type has a part builder")
        table = self._types[part.kind]
        if part.name in table and not replace:
            raise ValueError(f"{part.kind} type {part.name!r} is registered already")
        old = table.get(part.name)
        table[part.name] = part
        try:
            for fn in self._listeners:
                fn(part)
        except Exception:  # a listener checks before it changes anything: undo the table
            if old is None:
                del table[part.name]
            else:
                table[part.name] = old
            raise
        return part

    def part(self, kind: str, name: str) -> PartType:
        """The registered type ``name`` of ``kind`` (the plugins are loaded first).

        Parameters
        ----------
        kind : str
            One of :data:`KINDS`.
        name : str
            The section's ``type``.

        Returns
        -------
        PartType

        Raises
        ------
        KeyError
            Naming the registered types of that kind.
        """
        self.load_plugins()
        table = self._types[kind]
        if name not in table:
            raise KeyError(
                f"no {kind} type {name!r} is registered; registered: {', '.join(table)}"
            )
        return table[name]

    def names(self, kind: str) -> tuple[str, ...]:
        """The registered type names of ``kind``, in registration order (the plugins
        are loaded first).

        Parameters
        ----------
        kind : str
            One of :data:`KINDS`.

        Returns
        -------
        tuple of str
        """
        self.load_plugins()
        return tuple(self._types[kind])

    def types(self, kind: str) -> tuple[PartType, ...]:
        """The registered types of ``kind``, in registration order (the plugins are
        loaded first).

        Parameters
        ----------
        kind : str
            One of :data:`KINDS`.

        Returns
        -------
        tuple of PartType
        """
        self.load_plugins()
        return tuple(self._types[kind].values())

    def subscribe(self, fn: Callable[[PartType], None]) -> None:
        """Call ``fn(part)`` after each later registration.

        Parameters
        ----------
        fn : callable
            ``fn(part)``; raising refuses the registration.
        """
        self._listeners.append(fn)

    def load_plugins(self, modules: str | None = None) -> None:
        """Import the part modules named by :data:`PLUGINS_ENV` and the ``pvfc.parts``
        entry points, once per process (later calls return at once).

        Parameters
        ----------
        modules : str, optional
            Comma-separated module names (default: the environment variable).

        Raises
        ------
        ImportError
            Naming the module that could not be imported.
        """
        if self._plugins_loaded:
            return
        self._plugins_loaded = True  # first: a plugin module may look types up itself
        names = os.environ.get(PLUGINS_ENV, "") if modules is None else modules
        for name in (n.strip() for n in names.split(",")):
            if name:
                try:
                    importlib.import_module(name)
                except ImportError as e:
                    raise ImportError(f"{PLUGINS_ENV}: cannot import {name!r}: {e}") from e
        for ep in metadata.entry_points(group=ENTRY_POINTS):
            obj = ep.load()
            if callable(obj):
                obj()


#: the registry of this process
PARTS = Registry()


def load_plugins(modules: str | None = None) -> None:
    """:meth:`Registry.load_plugins` of :data:`PARTS`.

    Parameters
    ----------
    modules : str, optional
        Comma-separated module names (default: ``$PVFC_PLUGINS``).
    """
    PARTS.load_plugins(modules)


def register_controller(
    name: str, config: type, build: Callable | str, *, passive: bool = False,
    paced: bool = False, per_robot: bool = False, replace: bool = False,
) -> PartType:  # fmt: skip
    """Register a controller type (``controller.type: NAME``).

    Parameters
    ----------
    name : str
        The type's name.
    config : type
        Its section's model: a subclass of
        :class:`pvfc.scenarios.schema.ControllerSpecBase` (the believed model, ``v_I``, the
        shared gains) with ``type: Literal[name] = name`` and its own fields.
    build : callable or str
        ``build(scenario, context) -> Controller`` (:class:`pvfc.parts.Controller`).
    passive : bool
        The law claims passivity (its virtual energy is bounded by
        :meth:`~pvfc.parts.Controller.energy_levels`): the energy warnings apply and
        the analysis accepts it.
    paced : bool
        It drives a self-paced reference (``field.type: figure_eight``).
    per_robot : bool
        Its robots run :mod:`pvfc.control.decentralized`'s per-robot step (the
        ``schedule:`` section and ``network.split`` need it; :class:`PartType`).
    replace : bool
        Replace a type of that name registered before.

    Returns
    -------
    PartType
    """
    return PARTS.register(
        PartType("controller", name, config, build, passive=passive, paced=paced,
                 per_robot=per_robot), replace=replace,
    )  # fmt: skip


def register_sensor(name: str, config: type, build: Callable | str, *,
                    replace: bool = False) -> PartType:  # fmt: skip
    """Register a sensor-suite type (``sensors.type: NAME``): every robot's sensors.

    Parameters
    ----------
    name : str
        The type's name.
    config : type
        Its section's model: a subclass of :class:`pvfc.scenarios.schema.SensorsSpecBase`
        with ``type: Literal[name] = name``.
    build : callable or str
        ``build(scenario, context) -> Sensors`` (:class:`pvfc.parts.Sensors`).
    replace : bool
        Replace a type of that name registered before.

    Returns
    -------
    PartType
    """
    return PARTS.register(PartType("sensors", name, config, build), replace=replace)


def register_plant(name: str, config: type, build: Callable | str, *, traced: bool = False,
                   replace: bool = False) -> PartType:  # fmt: skip
    """Register a plant type (``plant.type: NAME``).

    Parameters
    ----------
    name : str
        The type's name.
    config : type
        Its section's model: a subclass of :class:`pvfc.scenarios.schema.PlantSpecBase`
        (wheel friction, torque limit) with ``type: Literal[name] = name``.
    build : callable or str
        ``build(scenario, context) -> Plant`` (:class:`pvfc.parts.Plant`).
    traced : bool
        It is a JAX function of its parameters inside the compiled loop (its robots,
        payload and initial state are traced parameters; its log can be streamed);
        the default ``False`` compiles them in, which is always right.
    replace : bool
        Replace a type of that name registered before.

    Returns
    -------
    PartType
    """
    return PARTS.register(PartType("plant", name, config, build, traced=traced), replace=replace)


def register_reference(name: str, config: type, build: Callable | str, *,
                       modulable: bool = True, part: Callable | str | None = None,
                       replace: bool = False) -> PartType:  # fmt: skip
    """Register a reference type, the task (``field.type: NAME``): its field, and
    optionally the whole task part (``part``).

    Parameters
    ----------
    name : str
        The type's name.
    config : type
        Its section's model: a subclass of :class:`pvfc.scenarios.schema.FieldSpecBase`
        with ``type: Literal[name] = name``.
    build : callable or str
        ``build(spec) -> field``: the velocity field (:class:`pvfc.fields.FieldBase`) of
        the section ``spec``, the scenario's ``field`` or the field an obstacle field
        wraps; a field depends on its own section only (the metrics rebuild it from a
        result file's scenario). The task's orientation reference and self-pacing come
        from the controller's section and the field (:func:`pvfc.scenarios.build.build`)
        unless ``part`` is given.
    modulable : bool
        Obstacles may wrap it (``field.type: obstacles`` with it as ``field.field``;
        the obstacles' task is then pvfc's around the modulated field).
    part : callable or str, optional
        ``part(scenario, field, orientation) -> Reference``: the task part itself (a
        :class:`pvfc.parts.Reference`, e.g. with a state or an orientation reference of
        its own) for a scenario whose ``field`` is this type; ``field`` is what
        ``build`` made of the section, ``orientation`` the controller's orientation
        reference (``radial`` for a controller without one). Default: pvfc's
        :class:`~pvfc.fields.reference.FieldReference` (or, for a self-paced path,
        :class:`~pvfc.fields.reference.PacedReference`) around the field.
    replace : bool
        Replace a type of that name registered before.

    Returns
    -------
    PartType
    """
    return PARTS.register(
        PartType("reference", name, config, build, modulable=modulable, part=part),
        replace=replace,
    )
