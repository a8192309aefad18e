"""The variables of a system of FMU instances: connections, names, values.

:class:`SystemVariables` holds the variables of every instance (from the model
descriptions) and checks what a user names in a system: connections (both ends
exist, output to input, one source per input, matching types), start values (each
checked against its variable's FMI type and range, :func:`tpsmc.runtime.variables.check_value`)
and recorded variables.  The master (:mod:`tpsmc.cosim.master`), the SSP export
(:mod:`tpsmc.cosim.ssp`) and the container FMU (:mod:`tpsmc.cosim.container`) all
check through it, so they give the same messages.
"""

from __future__ import annotations

import difflib
import re
from dataclasses import dataclass
from typing import Mapping

from .fmi import CONNECTION_KIND, ConfigurationError, UnknownVariableError

__all__ = ["Connection", "parse_connections", "split_name", "SystemVariables",
           "is_instance_name"]

_INSTANCE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def is_instance_name(name) -> bool:
    """True for an allowed instance (component) name: an identifier, so that
    ``"instance.variable"`` splits at the first dot."""
    return isinstance(name, str) and _INSTANCE_NAME.fullmatch(name) is not None


@dataclass(frozen=True)
class Connection:
    """``source`` output -> ``destination`` input, both ``"instance.variable"``."""

    source: str
    destination: str

    def __str__(self):
        return f"{self.source} -> {self.destination}"


def split_name(name: str) -> tuple[str, str]:
    """``("instance", "variable")`` of ``"instance.variable"`` (the variable may hold dots)."""
    if not isinstance(name, str) or "." not in name:
        raise ConfigurationError(
            f"variable name {name!r} must have the form 'instance.variable'")
    inst, var = name.split(".", 1)
    return inst, var


def parse_connections(connections) -> list[Connection]:
    """:class:`Connection` objects of the ``connections`` argument of :class:`CoSimulation`
    (pairs, ``"a.y -> b.u"`` strings, Connections or a mapping source -> input(s))."""
    if connections is None:
        return []
    if isinstance(connections, Mapping):
        pairs = []
        for src, dst in connections.items():
            if isinstance(dst, (list, tuple)):
                pairs += [(src, d) for d in dst]
            else:
                pairs.append((src, dst))
    else:
        pairs = list(connections)
    out = []
    for item in pairs:
        if isinstance(item, Connection):
            out.append(item)
            continue
        if isinstance(item, str) and "->" in item:
            item = tuple(s.strip() for s in item.split("->"))
        if not (isinstance(item, (tuple, list)) and len(item) == 2
                and all(isinstance(s, str) for s in item)):
            raise ConfigurationError(
                f"a connection must be a pair ('a.y', 'b.u') or the string 'a.y -> b.u', "
                f"got {item!r}")
        out.append(Connection(item[0], item[1]))
    return out


class SystemVariables:
    """The variables of a system of FMU instances, and the checks of names and values.

    The master (:class:`CoSimulation`) and the SSP export (:mod:`tpsmc.cosim.ssp`)
    validate connections, start values and recorded variables with it, so
    both give the same messages.

    Parameters
    ----------
    models : mapping of str -> mapping of str -> fmpy ModelVariable
        Instance name -> {variable name: variable} (from the model descriptions).
    states : mapping of str -> set of str, optional
        Instance name -> the variables that are its states: they may be the source of a
        connection whatever their causality (a plant's local states).
    settable_states : mapping of str -> set of str, optional
        Instance name -> the continuous states that take start values whatever their
        causality and initial (a Model Exchange instance sets them as continuous
        states).
    """

    def __init__(self, models: Mapping[str, Mapping], *, states: Mapping | None = None,
                 settable_states: Mapping | None = None):
        self.models = {name: dict(vs) for name, vs in models.items()}
        self.states = {name: set(vs) for name, vs in dict(states or {}).items()}
        self.settable_states = {name: set(vs) for name, vs in dict(settable_states or {}).items()}

    def variable_names(self, causality: str | None = None) -> list[str]:
        """Every ``"instance.variable"`` name (optionally of one causality)."""
        return [f"{i}.{n}" for i, vs in self.models.items() for n, v in vs.items()
                if causality is None or v.causality == causality]

    def variable(self, name: str):
        """``(instance name, fmpy ModelVariable)`` of ``"instance.variable"``.

        Raises
        ------
        UnknownVariableError
            With the closest existing names.
        """
        inst_name, var_name = split_name(name)
        variables = self.models.get(inst_name)
        if variables is None:
            close = difflib.get_close_matches(inst_name, list(self.models), n=3)
            raise UnknownVariableError(
                f"unknown instance {inst_name!r} in {name!r}; instances: {list(self.models)}"
                + (f"; did you mean {close}?" if close else ""))
        v = variables.get(var_name)
        if v is None:
            close = difflib.get_close_matches(name, self.variable_names(), n=5, cutoff=0.6)
            if not close:
                close = difflib.get_close_matches(var_name, list(variables), n=5, cutoff=0.4)
                close = [f"{inst_name}.{c}" for c in close]
            raise UnknownVariableError(
                f"unknown variable {name!r}: instance {inst_name!r} has no variable {var_name!r}"
                + (f"; close matches: {close}" if close else
                   f"; its variables: {sorted(variables)[:20]}"))
        return inst_name, v

    def check_connections(self, conns: list[Connection]) -> list[Connection]:
        """``conns`` checked: known names, output (or state) -> input, matching types, one
        source per input."""
        seen: dict[str, Connection] = {}
        for c in conns:
            si, sv = self.variable(c.source)
            di, dv = self.variable(c.destination)
            if sv.causality != "output" and sv.name not in self.states.get(si, ()):
                raise ConfigurationError(
                    f"connection {c}: the source must be an output (or a state of the "
                    f"instance), {c.source!r} has causality {sv.causality!r}")
            if dv.causality != "input":
                raise ConfigurationError(
                    f"connection {c}: the destination must be an input, {c.destination!r} has "
                    f"causality {dv.causality!r}")
            if sv.type not in CONNECTION_KIND or dv.type not in CONNECTION_KIND or CONNECTION_KIND[sv.type] != CONNECTION_KIND[dv.type]:
                raise ConfigurationError(
                    f"connection {c}: types {sv.type} -> {dv.type} are not allowed; both ends must "
                    f"be Real, Integer/Enumeration or Boolean")
            if c.destination in seen:
                raise ConfigurationError(
                    f"input {c.destination!r} has two sources: {seen[c.destination]} and {c}")
            seen[c.destination] = c
        return conns

    def check_record(self, record):
        """``(columns, [(column, instance, variable), ...])`` of a ``record`` argument
        (see :class:`CoSimulation`)."""
        if record is None:
            pairs = [(n, n) for n in self.variable_names("output")]
        elif isinstance(record, Mapping):
            pairs = list(record.items())
        elif isinstance(record, str):
            raise ConfigurationError(
                f"record must be a list of names or a mapping, got the string {record!r}")
        else:
            pairs = [(n, n) for n in record]
        columns, seen = ["time"], {"time"}
        resolved = []
        for col, name in pairs:
            if not isinstance(col, str) or not col:
                raise ConfigurationError(f"record column names must be non-empty strings, got {col!r}")
            if col in seen:
                raise ConfigurationError(f"record column {col!r} appears twice (or is the reserved 'time')")
            inst, v = self.variable(name)
            if v.type not in CONNECTION_KIND:
                raise ConfigurationError(
                    f"cannot record {name!r} of type {v.type}; allowed: Real, Integer, Enumeration, Boolean")
            seen.add(col)
            columns.append(col)
            resolved.append((col, inst, v))
        return columns, resolved

    def coerce(self, name: str, v, value):
        """``value`` as the Python value of the FMI type of variable ``v`` (named ``name``).

        The entry point of every value that goes to an FMU: the master's start
        values, the SSP export and simulation, the container FMU's parameters and
        the studies call it.  The check itself is
        :func:`tpsmc.runtime.variables.check_value` (the one the variable tables use,
        so ``tpsmc simulate --set`` gives the same message): the value must have
        the variable's type, lie in that type's range (an FMI 2.0 Integer is 32
        bits; nothing is wrapped) and in the ``min``/``max`` the variable
        declares; reals must be finite.

        Raises
        ------
        ConfigurationError
            E.g. ``"plant.w_seed = 99999999999 must be an integer in the 32-bit range
            of an FMI Integer [-2147483648, 2147483647]"``.
        """
        from ..runtime.variables import check_value
        try:
            return check_value(name, v.type, value, min=getattr(v, "min", None),
                               max=getattr(v, "max", None))
        except ValueError as exc:
            raise ConfigurationError(str(exc)) from None

    def resolve_values(self, values: Mapping) -> dict[str, list]:
        """``{instance: [(ModelVariable, value), ...]}``, validated."""
        if not isinstance(values, Mapping):
            raise ConfigurationError(f"start values must be a mapping name -> value, got {values!r}")
        out: dict[str, list] = {}
        for name, value in values.items():
            inst, v = self.variable(name)
            if v.variability == "constant":
                raise ConfigurationError(f"cannot set {name!r}: it is a constant")
            if not (v.causality in ("parameter", "input") or v.initial in ("exact", "approx")
                    or v.name in self.settable_states.get(inst, ())):
                raise ConfigurationError(
                    f"cannot set {name!r} (causality {v.causality!r}, initial {v.initial!r}); "
                    f"allowed: parameters, inputs, variables with initial 'exact' or 'approx' "
                    f"and the continuous states of a Model Exchange instance")
            out.setdefault(inst, []).append((v, self.coerce(name, v, value)))
        return out
