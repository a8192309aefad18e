"""Plant models: one description per plant, shared by the TP transformation, the reference
simulation and both plant FMUs.

A plant is named three ways (:func:`get_plant`):

* a bundled plant file by name: ``"paper27"`` (the paper's (27)), ``"tora"``,
  ``"duffing"`` (:func:`bundled_plants`; the files are in ``plant_models/plants/``);
* the path of a user's plant file (``"duffing.toml"``, relative to ``base_dir``);
* a plant written in Python: ``"package.module:NAME"`` naming a
  :class:`~plant_models.base.PlantModel` (such a plant gets PythonFMU units only).

Plant files are described in :mod:`plant_models.plant_file` and docs/plants.md.
"""

from __future__ import annotations

from tpsmc.runtime.errors import TPSMCError

from .base import ParamInfo, PlantModel, make_params_type
from .disturbance import Disturbance

__all__ = ["PlantModel", "ParamInfo", "Disturbance", "make_params_type", "get_plant",
           "bundled_plants", "PlantError"]

_CACHE: dict = {}


class PlantError(TPSMCError, ValueError):
    """A plant reference cannot be resolved (unknown name, missing file, bad Python plant)."""


def _bundled_dir():
    from importlib import resources
    return resources.files("plant_models") / "plants"


def bundled_plants() -> list[str]:
    """Names of the bundled plant files (sorted)."""
    return sorted(p.name[:-5] for p in _bundled_dir().iterdir() if p.name.endswith(".toml"))


def _python_plant(ref: str):
    import importlib
    import inspect
    mod_name, _, attr = ref.partition(":")
    try:
        module = importlib.import_module(mod_name)
    except ImportError as exc:
        raise PlantError(f"plant {ref!r}: cannot import module {mod_name!r} ({exc})") from None
    plant = getattr(module, attr, None)
    if not isinstance(plant, PlantModel):
        raise PlantError(f"plant {ref!r}: {mod_name}.{attr} is "
                         f"{'missing' if plant is None else type(plant).__name__}, "
                         f"not a plant_models.PlantModel")
    import dataclasses
    import hashlib
    try:
        text = inspect.getsource(module)
    except (OSError, TypeError):
        text = None
    digest = hashlib.sha256(f"{ref}\n{text}".encode()).hexdigest()
    return dataclasses.replace(plant, source=ref, reference=ref, module_source=text,
                               digest=digest)


def get_plant(ref: str, base_dir=None) -> PlantModel:
    """The plant ``ref``: a bundled name, a plant file path, or ``"package.module:NAME"``.

    Parameters
    ----------
    ref : str
    base_dir : path, optional
        Relative plant file paths are taken relative to it (a scenario's folder);
        default: the current folder.

    Returns
    -------
    PlantModel
        Loaded once per file content (cached).

    Raises
    ------
    PlantError, plant_models.plant_file.PlantFileError
        Unknown name, missing or invalid file, a Python reference that is not a
        PlantModel.
    """
    from pathlib import Path

    from .plant_file import parse_plant_text, read_plant_text

    if not isinstance(ref, str) or not ref.strip():
        raise PlantError(f"a plant is named by a string (a bundled name "
                         f"{bundled_plants()}, a plant file or 'package.module:NAME'), "
                         f"got {ref!r}")
    if ref in bundled_plants():
        key = ("bundled", ref)
        if key not in _CACHE:
            text = (_bundled_dir() / f"{ref}.toml").read_text(encoding="utf-8")
            _CACHE[key] = parse_plant_text(text, f"<bundled {ref}>").plant_model(reference=ref)
        return _CACHE[key]
    looks_like_file = ref.endswith(".toml") or "/" in ref or "\\" in ref
    if ":" in ref and not looks_like_file:
        return _python_plant(ref)
    path = Path(ref)
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    if not path.exists():  # a folder or a FIFO is refused as such when it is read
        raise PlantError(f"unknown plant {ref!r}: neither a bundled plant {bundled_plants()} nor "
                         f"an existing plant file ({str(path)!r} not found) nor "
                         f"'package.module:NAME'")
    text = read_plant_text(path, origin=ref)
    import hashlib
    key = ("file", str(path.resolve()), hashlib.sha256(text.encode("utf-8")).hexdigest())
    if key not in _CACHE:
        _CACHE[key] = parse_plant_text(text, ref).plant_model(reference=ref)
    return _CACHE[key]
