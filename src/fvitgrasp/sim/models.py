"""Where the robot, gripper, bin and YCB object models come from.

Every model is named by a ``package://drake_models/...`` URL, exactly as Drake resolves it.
On a user's machine Drake downloads the ``drake_models`` package by itself the first time it is
needed (it is a *remote* package in Drake's default package map). Machines without that
download (CI, air-gapped workstations) point the environment variable
:data:`DRAKE_MODELS_ENV` at a local copy of the package; :func:`configure_package_map` then
replaces the remote entry by that folder (``Remove`` then ``Add``: ``Add`` alone refuses while
the remote entry exists) and checks that every file this project loads is there, so a missing
or incomplete folder fails with the path it looked for instead of a parser error deep inside
Drake.

pydrake is imported inside the functions only (``fvitgrasp.sim`` must stay importable without it).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

DRAKE_MODELS_ENV = "FVITGRASP_DRAKE_MODELS"
"""Environment variable: a local folder that replaces Drake's remote ``drake_models`` package."""

PACKAGE = "drake_models"

IIWA7_URL = "package://drake_models/iiwa_description/sdf/iiwa7_with_box_collision.sdf"
WSG_URL = "package://drake_models/wsg_50_description/sdf/schunk_wsg_50_with_tip.sdf"
WSG_WELDED_URL = "package://drake_models/wsg_50_description/sdf/schunk_wsg_50_welded_fingers.sdf"
BIN_URL = "package://drake_models/manipulation_station/bin2.sdf"


@dataclass(frozen=True)
class ObjectModel:
    """One graspable object of the catalogue.

    ``body`` is the name of its single link (the free body whose pose the episode tracks);
    ``half_extent`` (m) is the largest distance of its collision shape from the body origin
    along any body axis: it sets a drop's height above the floor. ``half_size`` (m, per
    body axis) bounds the collision shape about the body origin (the SDF's ``<collision>``
    box, offset included; a cylinder's radius twice, then half its length): a whole-bin drop
    rotates it to find the object's footprint, so that the object starts inside the bin
    however close to a wall it is dropped.
    """

    name: str
    url: str
    body: str
    half_extent: float
    half_size: tuple[float, float, float]


def _ycb(name: str, body: str, half_extent: float, half_size: tuple[float, float, float]) -> ObjectModel:
    return ObjectModel(name, f"package://drake_models/ycb/{name}.sdf", body, half_extent, half_size)


OBJECTS: dict[str, ObjectModel] = {
    o.name: o
    for o in (
        # half sizes from the collision shapes of drake_models/ycb/*.sdf (the mustard
        # bottle's box sits 15 mm off its body origin along y, the can's cylinder lies along y)
        _ycb("003_cracker_box", "base_link_cracker", 0.104, (0.079, 0.1037, 0.0329)),
        _ycb("004_sugar_box", "base_link_sugar", 0.086, (0.04335, 0.08515, 0.01955)),
        _ycb("005_tomato_soup_can", "base_link_soup", 0.051, (0.03185, 0.04995, 0.03185)),  # axis along body y
        _ycb("006_mustard_bottle", "base_link_mustard", 0.096, (0.045, 0.09515, 0.0261)),
        _ycb("009_gelatin_box", "base_link_gelatin", 0.042, (0.0416, 0.03355, 0.012)),
        _ycb("010_potted_meat_can", "base_link_meat", 0.048, (0.0478, 0.03875, 0.0258)),
    )
}
"""The six YCB objects of Drake's ``drake_models/ycb`` package, by name."""


def object_names() -> list[str]:
    """Names of all known objects, sorted."""
    return sorted(OBJECTS)


def get_object(name: str) -> ObjectModel:
    """The catalogue entry for ``name``; an unknown name raises ``ValueError`` listing the known ones."""
    try:
        return OBJECTS[name]
    except KeyError:
        raise ValueError(
            f"unknown object {name!r}; known objects: {', '.join(object_names())}"
        ) from None


def _relative(url: str) -> str:
    prefix = f"package://{PACKAGE}/"
    if not url.startswith(prefix):
        raise ValueError(f"model URL {url!r} is not inside package://{PACKAGE}/")
    return url[len(prefix):]


def required_files(object_name: str | None = None) -> list[str]:
    """Files (relative to the package folder) the station loads, for one object or all of them."""
    urls = [IIWA7_URL, WSG_URL, WSG_WELDED_URL, BIN_URL]
    objects = [get_object(object_name)] if object_name else list(OBJECTS.values())
    urls += [o.url for o in objects]
    files = ["package.xml"] + [_relative(u) for u in urls]
    return files


def check_models_folder(folder: str | os.PathLike, object_name: str | None = None) -> Path:
    """Check that ``folder`` holds every model file the station loads.

    Raises ``FileNotFoundError`` naming the first file that is missing (and the environment
    variable that pointed there), so a wrong or incomplete copy is obvious: the model files
    themselves, then every ``package://drake_models/...`` file (meshes) they refer to.
    """
    root = Path(folder).expanduser()
    if not root.is_dir():
        raise FileNotFoundError(
            f"{DRAKE_MODELS_ENV}={folder!s}: folder not found (looked for {root / 'package.xml'})"
        )
    for rel in required_files(object_name):
        path = root / rel
        if not path.is_file():
            raise FileNotFoundError(
                f"{DRAKE_MODELS_ENV}={folder!s} is incomplete: model file not found: {path}"
            )
    for rel in required_files(object_name):
        if not rel.endswith((".sdf", ".urdf")):
            continue
        for ref in _package_references(root / rel):
            if not (root / ref).is_file():
                raise FileNotFoundError(
                    f"{DRAKE_MODELS_ENV}={folder!s} is incomplete: {root / rel} refers to "
                    f"package://{PACKAGE}/{ref}, which is missing ({root / ref})")
            if ref.endswith(".gltf"):
                for part in _gltf_files(root / ref):
                    if not part.is_file():
                        raise FileNotFoundError(
                            f"{DRAKE_MODELS_ENV}={folder!s} is incomplete: {root / ref} refers to "
                            f"{part.name}, which is missing ({part})")
    return root


def _gltf_files(gltf: Path) -> list[Path]:
    """The buffer and image files a glTF file names by relative URI."""
    import json

    try:
        data = json.loads(gltf.read_text())
    except (OSError, ValueError):
        return []  # Drake reports an unreadable mesh itself
    uris = [item.get("uri", "") for key in ("buffers", "images") for item in data.get(key, [])]
    return [gltf.parent / u for u in uris if u and not u.startswith("data:")]


def _package_references(model_file: Path) -> list[str]:
    """Files (relative to the package) that ``model_file`` names by ``package://drake_models/``."""
    import re

    text = model_file.read_text(errors="replace")
    return sorted(set(re.findall(rf"package://{PACKAGE}/([^<>\"'\s]+)", text)))


_DOWNLOADED: set[str] = set()  # packages fetched (or found in Drake's cache) in this process
_CHECKED: set[tuple[str, str | None]] = set()


def _check_download(package_map) -> None:
    """Fetch the remote ``drake_models`` package now (Drake caches it) so that a machine
    without internet gets one line saying what to set, not a page of download errors from
    deep inside the first parse."""
    if PACKAGE in _DOWNLOADED or not package_map.Contains(PACKAGE):
        return
    import logging

    log = logging.getLogger("drake")
    level = log.level
    log.setLevel(logging.WARNING)  # "Downloading ..." is noise when it fails
    try:
        package_map.GetPath(PACKAGE)
    except RuntimeError as exc:
        lines = [line.strip(" <>") for line in str(exc).splitlines()]
        first = next((line for line in lines if "urlopen" in line), "") or next(
            (line for line in lines if "error" in line.lower()), "")
        raise FileNotFoundError(
            f"Drake's model package {PACKAGE} could not be downloaded{f' ({first})' if first else ''}; "
            f"on a machine without internet set {DRAKE_MODELS_ENV}=/path/to/{PACKAGE} (a local copy) "
            "or pass --models DIR") from None
    finally:
        log.setLevel(level)
    _DOWNLOADED.add(PACKAGE)


def local_models_folder() -> Path | None:
    """The folder named by :data:`DRAKE_MODELS_ENV`, or ``None`` when it is unset or empty."""
    value = os.environ.get(DRAKE_MODELS_ENV, "").strip()
    return Path(value) if value else None


def configure_package_map(package_map, object_name: str | None = None):
    """Point ``package_map``'s ``drake_models`` entry at the local folder, when one is set.

    ``package_map`` is a ``pydrake.multibody.parsing.PackageMap`` (e.g. ``parser.package_map()``).
    Without the environment variable the map is left as Drake made it (remote download).
    Returns the map.
    """
    folder = local_models_folder()
    if folder is None:
        _check_download(package_map)
        return package_map
    key = (str(folder), object_name)
    if key not in _CHECKED:  # once per process and folder: a few ms of file checks
        check_models_folder(folder, object_name)
        _CHECKED.add(key)
    root = Path(folder).expanduser()
    if package_map.Contains(PACKAGE):
        package_map.Remove(PACKAGE)
    package_map.Add(PACKAGE, str(root.resolve()))
    return package_map


def make_parser(plant, object_name: str | None = None):
    """A ``pydrake`` ``Parser`` for ``plant`` whose package map knows the local models folder."""
    from pydrake.multibody.parsing import Parser

    parser = Parser(plant)
    configure_package_map(parser.package_map(), object_name)
    return parser
