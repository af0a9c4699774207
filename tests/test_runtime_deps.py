"""The plain install (`pip install evaedge`, no extras) opens every format: AEDAT 4's LZ4 / zstd
packets and ROS 2 bags need only the core dependencies listed in pyproject.toml."""

import json
import re
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]


def _core_requirements() -> list[str]:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    return [re.split(r"[<>=!~ ;\[]", d, maxsplit=1)[0] for d in deps]


def _normal(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _closure(names: list[str]) -> set[str]:
    """The distributions the core requirements install, recursively (markers for this Python)."""
    seen, todo = set(), list(names)
    while todo:
        name = _normal(todo.pop())
        if name in seen:
            continue
        seen.add(name)
        try:
            requires = metadata.requires(name) or []
        except metadata.PackageNotFoundError:
            continue
        for req in requires:
            spec, _, marker = req.partition(";")
            if "extra" in marker:
                continue
            if marker.strip() and not _marker_holds(marker):
                continue
            todo.append(re.split(r"[<>=!~ (\[]", spec.strip(), maxsplit=1)[0])
    return seen


def _marker_holds(marker: str) -> bool:
    from packaging.markers import Marker

    return Marker(marker).evaluate()


def test_lz4_zstandard_and_rosbags_are_core_dependencies():
    core = {_normal(n) for n in _core_requirements()}
    assert {"lz4", "zstandard", "rosbags"} <= core
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert "torch==2.13.0" not in str(core)  # and torch stays out of the runtime
    assert all("lz4" not in d and "zstandard" not in d for d in extras["formats"])


_OPEN_AND_LIST = """
import json, sys
from evaedge.events import read_events
for path in sys.argv[1:]:
    read_events(path)
mods = sorted({m.split('.')[0] for m, v in sys.modules.items() if v is not None})
print(json.dumps(mods))
"""


def test_aedat4_and_rosbags_open_with_only_core_dependencies(real_file, random_events, tmp_path):
    from fixtures.real_data import REAL_DIR
    from test_readers import _aedat4_bytes

    ev = random_events(500, (64, 48), seed=2, t0_us=1_000)
    paths = []
    for code, name in ((1, "lz4"), (3, "zstd")):
        (tmp_path / f"{name}.aedat4").write_bytes(_aedat4_bytes(ev, code))
        paths.append(str(tmp_path / f"{name}.aedat4"))
    if (REAL_DIR / "ros2-evt3-db3").exists():
        paths.append(str(REAL_DIR / "ros2-evt3-db3"))
    out = subprocess.run([sys.executable, "-c", _OPEN_AND_LIST, *paths], capture_output=True,
                         text=True, check=True, cwd=ROOT)
    imported = json.loads(out.stdout.strip().splitlines()[-1])
    # modules the interpreter loads before any import (site's .pth hooks such as setuptools')
    bare = subprocess.run([sys.executable, "-c", "import sys, json; print(json.dumps(sorted("
                           "{m.split('.')[0] for m in sys.modules})))"], capture_output=True,
                          text=True, check=True)
    imported = sorted(set(imported) - set(json.loads(bare.stdout)))
    owners = metadata.packages_distributions()
    allowed = _closure(_core_requirements()) | {"evaedge"}
    third_party = {_normal(d) for m in imported for d in owners.get(m, [])}
    assert {"lz4", "zstandard"} <= third_party  # both codecs really went through their packages
    outside = sorted(third_party - allowed)
    assert not outside, f"reading needed packages outside the core dependencies: {outside}"
    assert "torch" not in imported
