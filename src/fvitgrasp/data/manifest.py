"""What a synthetic dataset's ``manifest.json`` says about each of its scenes.

``fvitgrasp simulate --generate-dataset`` writes a manifest beside the Cornell-layout files;
its ``scenes`` table names each scene's object and whether the scene is ``graspable`` at all
(an object resting so that no two-finger grasp exists, e.g. a cracker box lying flat). A
Cornell dataset has no manifest: every lookup here is then empty.
"""

from __future__ import annotations

import json
from pathlib import Path


def scene_info(dataset_root: str | Path) -> dict[str, dict]:
    """{scene id: {"object", "graspable"?}} from the dataset's manifest (empty without one).

    A manifest that is not a synthetic dataset's raises a ``ValueError`` naming it.
    """
    path = Path(dataset_root) / "manifest.json"
    if not path.is_file():
        return {}
    try:
        scenes = json.loads(path.read_text()).get("scenes", {})
    except (json.JSONDecodeError, AttributeError) as exc:
        raise ValueError(f"{path}: not a synthetic dataset manifest ({exc})") from None
    return {stem: {k: info[k] for k in ("object", "graspable") if k in info}
            for stem, info in scenes.items() if isinstance(info, dict) and "object" in info}

