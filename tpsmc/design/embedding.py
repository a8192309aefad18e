"""The quasi-LPV form of a plant chosen by the design it allows.

A plant whose form is derived (:mod:`plant_models.embedding`) has several exact
candidate forms.  :func:`best_embedding` transforms each into a TP model on the same
grid (points per scheduling variable) and with the same hull settings, judges each by
the largest decay rate its PDC design reaches (:func:`tpsmc.design.decay.max_decay_rate`,
under the same constraints), then by its vertex count, and returns the best with every
candidate's figure (:class:`EmbeddingSelection`), as
:func:`tpsmc.design.hull_choice.best_hull` does for hulls.

The work is bounded before it is done: a candidate whose grid has more points than
``max_grid_points`` or whose TP model has more than ``max_vertices`` vertex systems is
skipped (its ranks come from an HOSVD of its samples, which is cheap); of the others,
the ones with the fewest scheduling variables, then vertices, are judged, at most
``max_judged`` (:data:`MAX_JUDGED`).  Every candidate's record says what happened to it.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

from ..runtime.errors import DomainError, ModelError
from .decay import DecayRateResult, max_decay_rate
from .hull_choice import BEST_MAX_VERTICES, best_hull, pick_by_figure

__all__ = ["best_embedding", "EmbeddingSelection", "MAX_JUDGED", "RULE"]

#: Most candidates :func:`best_embedding` designs for (bisections of the decay rate).
MAX_JUDGED = 8
#: How the choice is made, as design.json records it.
RULE = ("largest feasible decay rate, then fewest vertices "
        "(tpsmc.design.embedding.best_embedding)")


@dataclass(frozen=True, eq=False)
class EmbeddingSelection:
    """The form :func:`best_embedding` chose, and every candidate's figure.

    Attributes
    ----------
    index : int
        The chosen candidate's position in the candidates given.
    candidate : object
        The chosen candidate (a :class:`plant_models.embedding.Candidate`).
    model : TPModel
        Its TP model (with the hull chosen when ``hull = "best"``).
    figure : DecayRateResult
        Its largest feasible decay rate.
    candidates : tuple of dict
        One record per candidate, in the order given: its own ``to_dict()`` (label,
        scheduling, form) and ``grid``, ``ranks``, ``n_vertices``, ``rate`` (None:
        infeasible at alpha = 0, or not judged), ``bracket``, ``limit``, ``n_solves``,
        ``hull`` and ``skipped`` (why it was not judged, or None).
    notes : tuple of str
        What the derivation did not build, and why.
    """

    index: int
    candidate: Any
    model: Any
    figure: DecayRateResult
    candidates: tuple
    notes: tuple = ()

    @property
    def label(self) -> str:
        return self.candidates[self.index]["label"]

    def to_dict(self) -> dict:
        """JSON-able: the rule, the chosen label and index, its figure, every candidate's
        record and the notes."""
        return {"rule": RULE, "label": self.label, "index": self.index,
                "n_vertices": int(self.model.n_vertices), "figure": self.figure.to_dict(),
                "candidates": [dict(c) for c in self.candidates], "notes": list(self.notes)}


def _check_int(name, value, low):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise DomainError(f"{name} must be an integer >= {low}; got {value!r}")
    return int(value)


def best_embedding(candidates, grid, *, hull: str = "cno", sv_tol: float = 1e-10, keep=None,
                   gamma=None, phi=None, damping=None, pairs="overlap", solver=None,
                   tol: float = 1e-3, max_vertices: int = BEST_MAX_VERTICES,
                   max_grid_points: int | None = None, max_judged: int = MAX_JUDGED,
                   notes=()) -> EmbeddingSelection:
    """The candidate form whose TP model allows the largest feasible decay rate.

    Parameters
    ----------
    candidates : sequence
        Each with ``lpv`` (``lpv(P)``, vectorized, as for
        :func:`tpsmc.design.tp.tp_transform`), ``domain`` (N pairs), ``dep`` (the
        dependency mask) and ``to_dict()``; :class:`plant_models.embedding.Candidate`.
    grid : int
        Grid points per scheduling variable (the candidates' N differ).
    hull : str
        A hull type of :func:`tpsmc.design.tp.tp_transform`, or ``"best"``: each
        candidate with the hull :func:`tpsmc.design.hull_choice.best_hull` chooses.
    sv_tol, keep
        As for ``tp_transform`` (``keep`` one integer, for every variable).
    gamma, phi, damping, pairs, solver, tol
        The constraints and settings of :func:`max_decay_rate`.
    max_vertices : int
        Candidates with more vertex systems are skipped.
    max_grid_points : int, optional
        Default :data:`tpsmc.design.tp.MAX_GRID_POINTS`; candidates beyond it are
        skipped before they are sampled.
    max_judged : int
        Most candidates judged.
    notes : sequence of str
        The derivation's notes, recorded with the choice.

    Returns
    -------
    EmbeddingSelection

    Raises
    ------
    DomainError
        No candidates, bad settings, or every candidate skipped (the reasons listed).

    Notes
    -----
    Ties (rates within ``tol``) go to fewer vertices, then to the earlier candidate.
    When no judged candidate is feasible at ``alpha = 0`` the first judged one is
    returned (its figure says so; the PDC design then explains the failure).
    """
    from .tp import MAX_GRID_POINTS, check_grid_points, hosvd_lpv, sample_lpv, tp_transform

    candidates = tuple(candidates)
    if not candidates:
        raise DomainError("best_embedding: no candidate forms")
    grid = _check_int("grid", grid, 2)
    max_vertices = _check_int("max_vertices", max_vertices, 1)
    max_judged = _check_int("max_judged", max_judged, 1)
    if keep is not None:
        keep = _check_int("keep", keep, 1)
    if max_grid_points is None:
        max_grid_points = MAX_GRID_POINTS
    records, viable = [], []
    for i, c in enumerate(candidates):
        N = len(c.domain)
        rec = {**c.to_dict(), "grid": [grid] * N, "ranks": None, "n_vertices": None,
               "rate": None, "bracket": None, "limit": None, "n_solves": 0, "hull": None,
               "skipped": None}
        records.append(rec)
        try:
            check_grid_points([grid] * N, N, max_grid_points)
            samples = sample_lpv(c.lpv, c.domain, [grid] * N, c.dep,
                                 max_grid_points=max_grid_points)
            ranks = hosvd_lpv(samples, dep=c.dep, sv_tol=sv_tol).ranks
        except (DomainError, ModelError) as exc:
            rec["skipped"] = str(exc)
            continue
        rec["ranks"] = [int(r) for r in ranks]
        vertices = math.prod(keep if keep is not None else r for r in ranks)
        rec["n_vertices"] = int(vertices)
        if vertices > max_vertices:
            rec["skipped"] = f"{vertices} vertices > max_vertices = {max_vertices}"
            continue
        viable.append((N, vertices, i))
    viable.sort()
    judged, models, figures = [], {}, {}
    constraints = dict(gamma=gamma, phi=phi, damping=damping, pairs=pairs, solver=solver, tol=tol)
    for _, _, i in viable:
        rec, c = records[i], candidates[i]
        if len(judged) >= max_judged:
            rec["skipped"] = (f"not judged: the {max_judged} candidates with the fewest "
                              f"scheduling variables, then vertices, were (max_judged = "
                              f"{max_judged}, tpsmc.design.embedding.MAX_JUDGED)")
            continue
        g = [grid] * len(c.domain)
        try:
            if hull == "best":
                chosen = best_hull(c.lpv, c.domain, g, sv_tol=sv_tol,
                                   keep=None if keep is None else [keep] * len(g), dep=c.dep,
                                   max_vertices=max_vertices, max_grid_points=max_grid_points,
                                   **constraints)
                model, fig = chosen.model, chosen.figure
                rec["hull"] = chosen.hull
            else:
                model = tp_transform(c.lpv, c.domain, g, hull=hull, sv_tol=sv_tol, keep=keep,
                                     dep=c.dep, max_grid_points=max_grid_points)
                fig = max_decay_rate(model, **constraints)
                rec["hull"] = model.hull
        except (DomainError, ModelError) as exc:
            rec["skipped"] = str(exc)
            continue
        judged.append(i)
        models[i], figures[i] = model, fig
        rec.update(n_vertices=int(model.n_vertices), rate=fig.rate, bracket=list(fig.bracket),
                   limit=fig.limit, n_solves=fig.n_solves)
    if not judged:
        raise DomainError("best_embedding: every candidate was skipped: "
                          + "; ".join(f"{r['label']}: {r['skipped']}" for r in records))
    pick = pick_by_figure(judged, figures, models, tol)
    return EmbeddingSelection(index=pick, candidate=candidates[pick], model=models[pick],
                              figure=figures[pick], candidates=tuple(records),
                              notes=tuple(notes))


# ---------------------------------------------------------------------------
# a derived plant chosen once per plant and settings

_CHOSEN: dict = {}
_CODE: list = []
#: Packages whose versions are part of a cached choice's key.
_VERSIONED = ("sympy", "numpy", "scipy", "cvxpy", "clarabel", "scs")


def _code_digest() -> str:
    """SHA-256 of what a choice is made by: the sources of ``plant_models`` and
    ``tpsmc.design`` and the versions of the numerical packages."""
    if not _CODE:
        import hashlib
        from importlib import metadata
        from pathlib import Path

        import plant_models

        h = hashlib.sha256()
        for root in (Path(plant_models.__file__).parent, Path(__file__).parent):
            for p in sorted(root.glob("*.py")):
                h.update(p.name.encode() + b"\0" + p.read_bytes() + b"\0")
        for name in _VERSIONED:
            try:
                h.update(f"{name}={metadata.version(name)}\n".encode())
            except metadata.PackageNotFoundError:
                h.update(f"{name}=-\n".encode())
        _CODE.append(h.hexdigest())
    return _CODE[0]


def derived_plant(plant, grid: int, *, hull: str = "cno", sv_tol: float = 1e-10, keep=None,
                  gamma=None, phi=None, damping=None, solver=None,
                  max_grid_points: int | None = None, admissible=None, admissible_key="",
                  log=None):
    """The plant of the best derived form of ``plant`` (whose form is derived: a plant
    file with ``[region]`` and no ``[lpv]``), and the record of the choice.

    The candidates of :func:`plant_models.embedding.derive_candidates` are judged by
    :func:`best_embedding` with these settings; ``admissible(candidate)`` may give a
    reason to leave a candidate out (a scenario's Assumption 2 check, ``C B(p) != 0``
    of one sign on its grid; ``admissible_key`` names it for the cache).  The choice is
    kept in this process and in the per-user cache (:mod:`tpsmc.cache`, folder
    ``embeddings``), keyed by the plant's digest, the settings and the code and package
    versions that make it: the next load of the same plant and settings parses the
    chosen plant file again (its checks run) instead of judging anew.

    Returns
    -------
    (plant_models.PlantModel, dict)
        The chosen form as a plant (a checked plant file with ``[[scheduling]]`` and
        ``[lpv]``), and :meth:`EmbeddingSelection.to_dict`.

    Raises
    ------
    DomainError, plant_models.plant_file.PlantFileError, tpsmc.cache.CacheError
    """
    import hashlib
    import json

    from plant_models.embedding import derive_candidates
    from plant_models.plant_file import PlantFileError, parse_plant

    from .. import cache

    settings = {"grid": grid, "hull": hull, "sv_tol": sv_tol, "keep": keep, "gamma": gamma,
                "phi": phi, "damping": damping, "solver": solver,
                "max_grid_points": max_grid_points}
    key = hashlib.sha256(json.dumps({"format": 1, "code": _code_digest(), "plant": plant.digest,
                                     "settings": settings, "admissible": admissible_key},
                                    sort_keys=True).encode()).hexdigest()[:40]
    if key in _CHOSEN:
        return _CHOSEN[key]
    pf = plant.source
    path = cache.cache_dir("embeddings") / f"{key}.json"
    try:
        record = cache.read_record(path)
        derived = parse_plant(record["definition"], record["origin"])
        out = derived.plant_model(reference=plant.reference), record["selection"]
        _CHOSEN[key] = out
        return out
    except (ValueError, KeyError, TypeError, PlantFileError):
        pass
    if log:
        log(f"deriving the LPV form of plant {plant.name} and judging its candidates "
            f"(cached for the next run)")
    derivation = derive_candidates(pf)
    cands, skipped = [], []
    for c in derivation.candidates:
        reason = admissible(c) if admissible is not None else None
        if reason is None:
            cands.append(c)
        else:
            skipped.append(f"{c.label}: left out: {reason}")
    if not cands:
        raise DomainError(f"plant {plant.name}: no derived form is admissible: "
                          + "; ".join(skipped))
    sel = best_embedding(cands, grid, hull=hull, sv_tol=sv_tol, keep=keep, gamma=gamma, phi=phi,
                         damping=damping, solver=solver, max_grid_points=max_grid_points,
                         notes=derivation.notes + tuple(skipped))
    chosen = sel.candidate.plant_file
    selection = sel.to_dict()
    cache.write_record(path, {"definition": chosen.definition, "origin": chosen.origin,
                              "selection": selection})
    out = chosen.plant_model(reference=plant.reference), selection
    _CHOSEN[key] = out
    return out
