"""Packaging: public API, typing marker, and import-time cost/side effects."""

import subprocess
import sys
from pathlib import Path

import sb3_pointcloud

ROOT = Path(__file__).resolve().parents[1]


def test_version_and_all():
    assert isinstance(sb3_pointcloud.__version__, str) and sb3_pointcloud.__version__.count(".") >= 2
    for name in sb3_pointcloud.__all__:
        assert hasattr(sb3_pointcloud, name), name
    assert (Path(sb3_pointcloud.__file__).parent / "py.typed").exists()


def test_torch_pin_admits_the_cpu_build():
    from importlib.metadata import requires

    from packaging.requirements import Requirement

    torch_req = next(Requirement(r) for r in requires("sb3_pointcloud") or [] if r.startswith("torch"))
    assert "2.13.0" in torch_req.specifier


def test_import_does_not_pull_heavy_optional_packages():
    """`import sb3_pointcloud` must not import mani_skill/sapien, rl_zoo3 or optuna (extras)."""
    code = (
        "import sys, sb3_pointcloud; "
        "bad = [m for m in ('mani_skill', 'sapien', 'rl_zoo3', 'optuna', 'dm_control') if m in sys.modules]; "
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_common_depends_on_nothing_above_it():
    """`common/` (extractors, buffers, policies) imports only itself and `pointcloud/`: no cycle with
    `drq/` (the aliases are registered by `sb3_pointcloud.policy_aliases`) nor with `viz/`."""
    import ast

    allowed = ("sb3_pointcloud.common", "sb3_pointcloud.pointcloud")
    offending = []
    for path in (ROOT / "sb3_pointcloud" / "common").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            for name in names:
                if name.startswith("sb3_pointcloud") and not name.startswith(allowed):
                    offending.append(f"{path.relative_to(ROOT)}:{node.lineno} imports {name}")
    assert not offending, offending
