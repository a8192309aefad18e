"""The controller designed from a plant FMU alone: its FTC form from the FMU's derivatives.

A scenario with ``[plant_fmu]`` and no ``plant_model`` has no plant file: its plant is
the FMU, and its quasi-LPV form is derived from the FMU's right-hand side
(:func:`fmu_plant`), through the FMU's Model Exchange interface (FMI 2.0 or 3.0):

1. ``f0(x) = f(x, 0)`` and ``g(x)`` from :func:`tpsmc.cosim.plant_fmu.affine_form` (the
   affinity in ``u`` checked at every point it is evaluated), ``df0/dx`` from
   :meth:`tpsmc.cosim.plant_fmu.ModelExchangeProbe.jacobian` (the FMU's directional
   derivatives where it provides them, else central differences scaled by the nominal
   values), all at ``t = 0`` with ``[plant_fmu.start]``;
2. ``f0(0) = 0`` checked (the origin is the equilibrium the controller regulates to);
3. the FTC embedding ``A(x) = integral over lambda in [0, 1] of df0/dx(lambda x)``,
   ``B(x) = g(x)`` (:func:`plant_models.ftc.ftc_form`, Gauss-Legendre quadrature by the
   rule the plant files' ``{ integral = ... }`` entries use), scheduled on the states on
   which ``A`` or ``B`` depend (found at random points of the region, to
   :data:`DEP_RTOL`; the others are held at 0 when sampled, and so is, per entry of
   ``[A B]``, every scheduling variable it does not depend on), each on its interval
   of ``[plant_fmu] region``; a form that depends on no state is scheduled on ``x[1]``
   (one vertex system), as a plant file's is;
4. the plant a :class:`plant_models.base.PlantModel` (:mod:`plant_models.sampled`)
   whose ``lpv`` samples the FMU; the samples are computed once per point and kept in
   this process and in the per-user cache (:mod:`tpsmc.cache`, folder ``fmu_forms``),
   keyed by :attr:`FmuForm.digest`: the FMU's bytes, the mapping, the start values,
   the region and the code that makes them.

The design pipeline (the TP transformation, the PDC LMIs, the check of the sliding
surface) is that of every scenario.  A plant FMU without a Model Exchange interface the
master can use needs a ``plant_model``.  :func:`load_any_scenario` loads every scenario
(the tpsmc commands and the studies use it); :func:`tpsmc.scenario.load_scenario` refuses
one designed from its FMU, naming this function.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

from plant_models.ftc import QUAD_RTOL, ftc_form
from plant_models.sampled import SampledSource, identifier, sampled_plant, state_identifiers

from ..runtime.errors import shown
from .plant_fmu import (AGREEMENT_POINTS, PlantFmuError, ModelExchangeProbe, affine_form,
                        plant_fmu_of, region_points)

__all__ = ["fmu_plant", "FmuForm", "load_any_scenario", "fmu_form_of", "DEP_RTOL",
           "QUAD_RTOLS", "ORIGIN_ATOL"]

#: The dependence probe's tolerance (relative to an entry's magnitude over the region),
#: by how the Jacobians are obtained: above their noise.
DEP_RTOL = {"directional derivatives": 1e-10, "central differences": 1e-6}
#: The quadrature's accuracy, by how the Jacobians are obtained.
QUAD_RTOLS = {"directional derivatives": QUAD_RTOL, "central differences": 1e-8}
#: ``|f0(0)|`` allowed, relative to the largest ``|f0|`` at the region's points.
ORIGIN_ATOL = 1e-12
_FORMAT = 1
_FORMS: dict = {}
_CODE: list = []


def _code_digest() -> str:
    """SHA-256 of the sources that make the samples."""
    if not _CODE:
        import plant_models

        h = hashlib.sha256()
        pm = Path(plant_models.__file__).parent
        for p in (pm / "ftc.py", pm / "sampled.py", Path(__file__),
                  Path(__file__).with_name("plant_fmu.py")):
            h.update(p.name.encode() + b"\0" + p.read_bytes() + b"\0")
        h.update(f"numpy={np.__version__}".encode())
        _CODE.append(h.hexdigest())
    return _CODE[0]


class _Sampler:
    """``f0``, ``g`` and ``df0/dx`` of the FMU as vectorized callables, through one Model
    Exchange probe held open while a batch is evaluated (:meth:`opened`)."""

    def __init__(self, fmu):
        self.fmu = fmu
        self.probe = None
        self.points = 0

    @contextlib.contextmanager
    def opened(self):
        if self.probe is not None:
            yield self.probe
            return
        self.probe = ModelExchangeProbe(self.fmu)
        try:
            yield self.probe
        finally:
            self.probe.close()
            self.probe = None

    def f0(self, X):
        with self.opened() as probe:
            self.points += len(X)
            return probe.f(X, 0.0)

    def g(self, X):
        with self.opened() as probe:
            self.points += 4 * len(X)
            return affine_form(probe, X).g

    def jacobian(self, X):
        with self.opened() as probe:
            self.points += len(X)
            return probe.jacobian(X, 0.0)[0]


class FmuForm:
    """The FTC form of a plant FMU (:func:`fmu_form_of`), its samples kept.

    Attributes
    ----------
    fmu : tpsmc.cosim.plant_fmu.PlantFmu
        Opened through Model Exchange.
    form : plant_models.ftc.FTCForm
    method : str
        How the Jacobians are obtained (``"directional derivatives"`` or ``"central
        differences"``).
    digest : str
        What the samples are of: the FMU's SHA-256, states, input, start values, region,
        and the code.
    affinity : float
        The largest deviation from affinity in ``u`` found at the region's points.
    source : plant_models.sampled.SampledSource
    """

    def __init__(self, fmu, where: str, name: str):
        self.fmu = fmu
        self.where = fmu.where
        spec = fmu.spec
        key = {"format": _FORMAT, "code": _code_digest(), "fmu": fmu.digest(),
               "states": list(spec.states), "input": spec.input,
               "start": {k: repr(v) for k, v in sorted(fmu.start.items())},
               "region": fmu.region.tolist()}
        self.digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()
        self._sampler = _Sampler(fmu)
        n = len(fmu.states)
        with self._sampler.opened() as probe:
            self.method = probe.method
            X = region_points(fmu, AGREEMENT_POINTS)
            self.affinity = affine_form(probe, X).deviation
            self._check_origin(probe, X)
            form = ftc_form(self._sampler.f0, self._sampler.g, [tuple(b) for b in fmu.region],
                            jacobian=self._sampler.jacobian,
                            rtol=QUAD_RTOLS[self.method], dep_rtol=DEP_RTOL[self.method])
        if not form.scheduled:  # constant A and B: one vertex system, on x[1]
            form = dataclasses.replace(form, scheduled=(0,), domain=(tuple(fmu.region[0]),),
                                       dep=np.zeros((n, n + 1, 1), dtype=bool))
        self.form = form
        self.constant = not form.dep.any()
        self._samples: dict = {}
        self._path = None
        self._load()
        start = _state_starts(fmu)
        self.source = SampledSource(
            name=identifier(name, "plant_fmu"), states=state_identifiers(fmu.states), scheduled=form.scheduled,
            domain=form.domain, x0=start, digest=self.digest,
            origin=str(fmu.path),
            description=f"plant FMU {fmu.path.name} (FTC form of its derivatives)",
            dep=form.dep.astype(int).tolist())

    def _check_origin(self, probe, X) -> None:
        n = len(self.fmu.states)
        f00 = probe.f(np.zeros((1, n)), 0.0)[0]
        scale = np.abs(probe.f(X, 0.0)).max(axis=0)
        bad = [j for j in range(n) if not abs(f00[j]) <= ORIGIN_ATOL * max(scale[j], 1.0)]
        if bad:
            j = bad[0]
            raise PlantFmuError(
                f"{self.where}: at x = 0, u = 0 the FMU's d({self.fmu.states[j]})/dt = "
                f"{float(f00[j])!r}, not 0: the design from the FMU embeds f0(x) = A(x) x "
                f"about the origin, which must be the equilibrium (f0(0) = 0; with "
                f"[plant_fmu.start]); shift the states in the model, or give a plant_model")

    # -- the samples -------------------------------------------------------------
    def _load(self) -> None:
        from .. import cache
        try:
            self._path = cache.cache_dir("fmu_forms") / f"{self.digest[:40]}.json"
        except cache.CacheError:
            self._path = None
            return
        record = cache.read_record(self._path)
        try:
            for k, v in record["samples"].items():
                self._samples[k] = np.array(v, dtype=float)
        except (TypeError, KeyError, ValueError, AttributeError):
            self._samples.clear()

    def _save(self) -> None:
        from .. import cache
        if self._path is None:
            return
        try:
            cache.write_record(self._path, {"digest": self.digest, "samples": {
                k: v.tolist() for k, v in self._samples.items()}})
        except cache.CacheError:
            pass  # the samples stay in this process; the next run computes them again

    @property
    def evaluations(self) -> int:
        """Points at which the FMU was evaluated in this process (a Jacobian counts 1)."""
        return self._sampler.points

    def lpv(self, P) -> np.ndarray:
        """``S(p) = [A(p) B(p)]`` at the scheduling points ``P``: (N,) -> (n, n+1),
        (K, N) -> (K, n, n+1).

        Each entry is taken at the point with the scheduling variables it does not depend
        on (:attr:`plant_models.ftc.FTCForm.dep`) set to 0: so it is exactly constant
        along them, as the mask says (central differences would otherwise leave their
        noise there), and an entry that depends on none is computed once.  Each point is
        computed once."""
        P = np.asarray(P, dtype=float)
        single = P.ndim <= 1
        N = len(self.form.scheduled)
        if (single and P.size != N) or (not single and (P.ndim != 2 or P.shape[1] != N)):
            raise ValueError(f"p must have N = {N} entries per point, got shape {P.shape}")
        P = P.reshape(-1, N)
        dep = self.form.dep
        out = np.empty((P.shape[0],) + dep.shape[:2])
        for pattern in sorted({tuple(bool(b) for b in dep[i, j])
                               for i in range(dep.shape[0]) for j in range(dep.shape[1])}):
            keep = np.array(pattern, dtype=bool)
            Q = np.where(keep, P, 0.0)
            S = self._at_points(Q)
            mask = (dep == keep).all(axis=2)
            out[:, mask] = S[:, mask]
        return out[0] if single else out

    def _at_points(self, P) -> np.ndarray:
        """The form's samples at the points ``P`` (K, N), each computed once."""
        P = np.ascontiguousarray(P, dtype=float) + 0.0  # -0.0 is 0.0
        keys = [row.tobytes().hex() for row in P]
        todo = list({k: i for i, k in enumerate(keys) if k not in self._samples}.values())
        if todo:
            with self._sampler.opened():
                S = self.form.lpv(P[todo])
            for i, s in zip(todo, S):
                self._samples[keys[i]] = s
            self._save()
        return np.stack([self._samples[k] for k in keys])

    def describe(self) -> list:
        """The derived form, as lines of text."""
        fmu, form = self.fmu, self.form
        lines = [f"designed from the FMU: the FTC form of its derivatives (Jacobians by "
                 f"{self.method}; affine in u at {AGREEMENT_POINTS} points of the region, "
                 f"largest deviation {self.affinity:.2g})"]
        if self.constant:
            lines.append(f"  A and B are constant: one vertex system (scheduled on "
                         f"{fmu.states[0]} for the form's sake)")
        for k, j in enumerate(form.scheduled):
            lo, hi = form.domain[k]
            lines.append(f"  p{k + 1} = {fmu.states[j]}  on [{lo!r}, {hi!r}]")
        held = [fmu.states[j] for j in range(len(fmu.states)) if j not in form.scheduled]
        if held:
            lines.append(f"  A and B do not depend on {', '.join(held)} (held at 0 when sampled)")
        return lines


def _state_starts(fmu) -> tuple:
    """The start values of the mapped states (0 where the FMU declares none)."""
    out = []
    for s in fmu.states:
        v = fmu.variables[s]
        start = getattr(v, "start", None)
        try:
            out.append(float(start) if start is not None else 0.0)
        except (TypeError, ValueError):
            out.append(0.0)
    return tuple(out)


def fmu_form_of(spec, where: str, name: str = "plant_fmu") -> FmuForm:
    """The :class:`FmuForm` of a ``[plant_fmu]`` table (kept per digest in this process).

    Raises
    ------
    PlantFmuError
        The FMU has no Model Exchange interface the master can use (a Co-Simulation FMU
        needs a ``plant_model``), the mapping does not fit, ``f`` is not affine in the
        input, or ``f0(0) != 0``.
    """
    from .archive import read_model_description
    from .model_exchange import model_exchange_problem

    path = Path(spec.path)
    md = read_model_description(path)
    problem = model_exchange_problem(md)
    if problem is not None:
        raise PlantFmuError(
            f"{where}, FMU {shown(str(path), 120)}: the controller is designed from the FMU "
            f"through its Model Exchange interface, which cannot be used: {problem}; a "
            f"Co-Simulation-only plant FMU needs a plant_model (the plant file the design "
            f"uses, checked against the FMU)")
    fmu = plant_fmu_of(dataclasses.replace(spec, interface="me"), where)
    st = path.stat()
    key = (repr(spec), st.st_mtime_ns, st.st_size, name)
    if key not in _FORMS:
        _FORMS.clear()  # one at a time
        _FORMS[key] = FmuForm(fmu, where, name)
    return _FORMS[key]


def fmu_plant(spec, where: str, name: str = "plant_fmu"):
    """The plant of a scenario designed from its plant FMU: a
    :class:`plant_models.base.PlantModel` whose LPV form is the FMU's FTC form
    (:class:`FmuForm`); what :func:`load_any_scenario` gives
    :class:`tpsmc.scenario.Scenario` as ``plant_from_fmu``."""
    form = fmu_form_of(spec, where, name)
    return sampled_plant(form.source, form.lpv, reference=str(spec.path))


def load_any_scenario(name_or_path, *, settings: dict | None = None):
    """:func:`tpsmc.scenario.load_scenario`, and a scenario with ``[plant_fmu]`` and no
    ``plant_model`` designed from its FMU (:func:`fmu_plant`).

    Raises
    ------
    tpsmc.scenario.ScenarioError, PlantFmuError, tpsmc.cosim.archive.ArchiveError
    """
    from ..scenario import load_scenario
    return load_scenario(name_or_path, settings=settings, plant_from_fmu=fmu_plant)
