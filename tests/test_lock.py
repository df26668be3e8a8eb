"""The lock files that `make demo` and `make test` install agree with pyproject.toml.

A range narrowed in pyproject.toml without `make lock`, a lock edited by hand, or a pin that
points at a local folder instead of PyPI fails here, before a user's install does.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
LOCKS = ROOT / "requirements"
ARCHES = ("x86_64", "aarch64")
PIN = re.compile(r"^([A-Za-z0-9_.-]+)==([^\s\\;]+)")


def read_lock(path: Path) -> dict[str, str]:
    """``{canonical name: version}`` of a hashed lock; asserts every pin carries a hash."""
    pins: dict[str, str] = {}
    current = None
    hashed: set[str] = set()
    for line in path.read_text().splitlines():
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        m = PIN.match(line)
        if m:
            current = canonicalize_name(m.group(1))
            assert current not in pins, f"{path.name}: {current} pinned twice"
            pins[current] = m.group(2)
        elif re.fullmatch(r"--hash=sha256:[0-9a-f]{64}( \\)?", stripped) and current is not None:
            hashed.add(current)
        else:  # an index, find-links or path option, a URL or an editable would not reproduce
            raise AssertionError(f"{path.name}: unexpected line {line!r}")
    assert pins, f"{path.name}: no pins"
    assert hashed == set(pins), f"{path.name}: pins without hashes: {sorted(set(pins) - hashed)}"
    return pins


def requirements(extras: tuple[str, ...]) -> list[Requirement]:
    """Direct requirements of cmpc with ``extras`` (self-references expanded)."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    out = [Requirement(r) for r in project["dependencies"]]
    todo, seen = list(extras), set()
    while todo:
        extra = todo.pop()
        if extra in seen:
            continue
        seen.add(extra)
        for r in map(Requirement, project["optional-dependencies"][extra]):
            if canonicalize_name(r.name) == "cmpc":
                todo.extend(r.extras)
            else:
                out.append(r)
    return out


def build_requirements() -> list[Requirement]:
    lines = (LOCKS / "build.in").read_text().splitlines()
    return [Requirement(x) for x in lines if x.strip() and not x.lstrip().startswith("#")]


@pytest.mark.parametrize("arch", ARCHES)
@pytest.mark.parametrize("kind, extras", [("demo", ()), ("test", ("test",))])
def test_lock_pins_every_direct_requirement_inside_its_range(arch, kind, extras):
    pins = read_lock(LOCKS / f"{kind}-py311-linux-{arch}.txt")
    for req in requirements(extras) + build_requirements():
        name = canonicalize_name(req.name)
        assert name in pins, f"{kind} lock for {arch}: {req} is not pinned"
        assert req.specifier.contains(pins[name], prereleases=True), (
            f"{kind} lock for {arch}: {name}=={pins[name]} is outside {req} (run make lock)"
        )


@pytest.mark.parametrize("arch", ARCHES)
def test_demo_lock_is_the_test_lock_at_the_same_versions(arch):
    demo = read_lock(LOCKS / f"demo-py311-linux-{arch}.txt")
    test = read_lock(LOCKS / f"test-py311-linux-{arch}.txt")
    assert set(demo) < set(test)
    assert {k: test[k] for k in demo} == demo
    # The plain install leaves out what only the test extras need.
    assert not {"pytest", "dask", "cvxpy"} & set(demo)
