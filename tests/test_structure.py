"""The package's structure: no import circles, the zoo files shipped as package data, and a wheel that works
installed outside the repository."""

from __future__ import annotations

import ast
import filecmp
import json
import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "sb3_pointcloud"


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """Every module of the package -> the package's modules it imports, at module level or inside functions
    (``from a.b import c`` imports ``a.b.c`` if that is a module, else ``a.b``; relative imports resolved)."""
    paths = {module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {name: set() for name in paths}
    for name, path in paths.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                graph[name] |= {a.name for a in node.names if a.name in paths}
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                for alias in node.names:
                    sub = f"{target}.{alias.name}"
                    if sub in paths:
                        graph[name].add(sub)
                    elif target in paths:
                        graph[name].add(target)
        graph[name].discard(name)
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return cycles


def test_the_cycle_finder_finds_circles():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert find_cycles(graph) == [["a", "b", "c"]]
    assert find_cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_circles_among_the_package_modules():
    graph = import_graph()
    assert "sb3_pointcloud.common.extractors" in graph["sb3_pointcloud.common.policies"]
    # function-level imports count too
    assert "sb3_pointcloud.envs.gym_mujoco" in graph["sb3_pointcloud.envs"]
    assert find_cycles(graph) == []


def test_the_point_cloud_layer_imports_nothing_above_it():
    """``pointcloud/`` (lifting, processing, layout, colours) is the bottom layer: ``common/``, ``envs/`` and
    ``viz/`` build on it, so it imports none of them."""
    graph = import_graph()
    bottom = {m: deps for m, deps in graph.items() if m.startswith("sb3_pointcloud.pointcloud")}
    assert "sb3_pointcloud.pointcloud.colors" in bottom
    assert all(d.startswith("sb3_pointcloud.pointcloud") for deps in bottom.values() for d in deps), bottom


def test_the_extractor_registry_is_one_literal_filled_by_no_import():
    """``EXTRACTORS`` is a literal in ``extractors.py`` naming every extractor, temporal ones included; no
    other module adds to it."""
    from sb3_pointcloud.common.extractors import EXTRACTORS

    assert sorted(EXTRACTORS) == [
        "cnn",
        "pointnet",
        "pointnet_keypoints",
        "pointnet_late",
        "pointnet_motion",
        "pointpatch",
        "pointpatch_st",
        "sparseconv",
    ]
    writers = [
        p for p in PACKAGE.rglob("*.py") if "EXTRACTORS" in p.read_text() and p.name != "extractors.py"
    ]
    assert not writers, f"{writers} touch the registry"


def test_the_zoo_files_live_in_one_place():
    """``zoo_hyperparams/`` is the one copy of the zoo files in the repository; a checkout (and an editable
    install) reads it in place, a wheel gets a copy made at build time (checked by the wheel test)."""
    from sb3_pointcloud.experiments.hyperparams import DEFAULT_ZOO_DIR, SOURCE_ZOO_DIR

    assert DEFAULT_ZOO_DIR == SOURCE_ZOO_DIR == ROOT / "zoo_hyperparams"
    names = sorted(p.name for p in SOURCE_ZOO_DIR.glob("*.yml"))
    assert "drq_pc.yml" in names
    tracked = subprocess.run(
        ["git", "ls-files", "*.yml"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.split()
    elsewhere = [p for p in tracked if Path(p).name in names and Path(p).parent != Path("zoo_hyperparams")]
    assert not elsewhere, f"second copies of zoo files: {elsewhere}"


def test_the_experiment_catalogue_is_one_short_module_per_family():
    """One module per experiment family, each readable in one sitting, assembled in ``configs``."""
    catalogue = PACKAGE / "experiments" / "catalogue"
    families = {p.stem for p in catalogue.glob("*.py")} - {"__init__"}
    assert families == {"common", "reacher3d", "temporal", "dmc", "planet100k", "maniskill"}
    for path in [*catalogue.glob("*.py"), PACKAGE / "experiments" / "configs.py"]:
        assert len(path.read_text().splitlines()) <= 300, path


def test_no_python_copy_of_the_paper_hyperparameters():
    """The paper's values live in the YAML only: no agent of any experiment carries a fallback table."""
    from sb3_pointcloud.experiments.configs import EXPERIMENTS

    assert all(not a.fallback_hyperparams for e in EXPERIMENTS.values() for a in e.agents)
    assert all(a.hyperparams_file for e in EXPERIMENTS.values() for a in e.agents)


def _test_env_site_packages() -> str:
    return sysconfig.get_paths()["purelib"]


@pytest.mark.slow
def test_the_wheel_works_installed_outside_the_repository(tmp_path):
    """Build the wheel, install it into a fresh virtual environment (its dependencies: the test
    environment's packages, without the editable checkout), and from a folder outside the repository run
    ``sb3-pointcloud experiments list`` and one tiny experiment, which must read the shipped YAML."""
    dist = tmp_path / "dist"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", dist, ROOT],
        check=True,
        cwd=tmp_path,
    )
    wheel = next(dist.glob("sb3_pointcloud-*.whl"))
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=False)
    python = env_dir / "bin" / "python"
    site = Path(
        subprocess.run(
            [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    )
    # The test environment's packages after the venv's own (a plain path: its .pth files, among them the
    # editable checkout's finder, are not run)
    (site / "test_env_packages.pth").write_text(_test_env_site_packages() + "\n")
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", python, "install", "--no-deps", "-q", wheel], check=True
    )
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env.update(MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), OMP_NUM_THREADS="1")
    where = subprocess.run(
        [python, "-c", "import sb3_pointcloud; print(sb3_pointcloud.__file__)"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    assert Path(where).is_relative_to(site), where  # the installed wheel, not the checkout
    listing = subprocess.run(
        [env_dir / "bin" / "sb3-pointcloud", "experiments", "list"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    assert "planet-100k" in listing.stdout and "reacher3d" in listing.stdout
    tiny = [
        *("experiments", "reacher3d", "--agents", "DrQ PointNet", "--seeds", "1", "--timesteps", "24"),
        *("--eval-episodes", "2", "--hp", "learning_starts=8", "batch_size=4", "--out", "runs/tiny"),
    ]
    subprocess.run([env_dir / "bin" / "sb3-pointcloud", *tiny], cwd=work, env=env, check=True)
    done = json.loads((work / "runs" / "tiny" / "drq-pointnet" / "seed_0" / "done.json").read_text())
    shipped = site / "sb3_pointcloud" / "zoo" / "hyperparams" / "drq_pc.yml"
    assert done["hyperparams_source"] == f"{shipped}:sb3_pointcloud/Reacher3D-pointcloud-v0"
    # the wheel's zoo files: a copy of zoo_hyperparams/, file by file
    repository = sorted((ROOT / "zoo_hyperparams").glob("*.yml"))
    assert sorted(p.name for p in shipped.parent.glob("*.yml")) == [p.name for p in repository]
    assert all(filecmp.cmp(p, shipped.parent / p.name, False) for p in repository)
