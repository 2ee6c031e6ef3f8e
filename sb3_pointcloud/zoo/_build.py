"""setuptools ``build_py`` that also installs ``sb3_pointcloud_zoo_hook.pth`` at the site-packages root and
copies the zoo files (``zoo_hyperparams/*.yml``, their one copy in the repository) into a regular wheel as
package data (``sb3_pointcloud/zoo/hyperparams/``). An editable install reads ``zoo_hyperparams/`` in place.

Used at build time only (``[tool.setuptools.cmdclass]`` in ``pyproject.toml``; setuptools loads this file by
path, so it must import nothing but setuptools). A regular wheel gets the ``.pth`` at its root (installed into
site-packages, recorded in RECORD, removed by ``pip uninstall``). An editable wheel (PEP 660) is assembled
from setuptools' ``install_lib`` folder instead of ``build_lib``, so there the ``.pth`` goes to that folder.
"""

from __future__ import annotations

import glob
import os
import shutil

from setuptools.command.build_py import build_py

PTH_NAME = "sb3_pointcloud_zoo_hook.pth"
#: One import line: .pth files run lines that start with ``import`` at every interpreter start.
PTH_CONTENT = "import sb3_pointcloud_zoo_hook\n"
#: The zoo files' folder in the source tree, and where a wheel gets them (inside the package)
ZOO_SOURCE = "zoo_hyperparams"
ZOO_PACKAGED = os.path.join("sb3_pointcloud", "zoo", "hyperparams")


class BuildPyWithZooHook(build_py):
    """``build_py`` + ``sb3_pointcloud_zoo_hook.pth``."""

    def run(self) -> None:
        super().run()
        self._zoo_files: list[str] = []
        if not getattr(self, "editable_mode", False):
            self._copy_zoo_files()
        if getattr(self, "editable_mode", False):
            target_dir = self.get_finalized_command("install").install_lib
        else:
            target_dir = self.build_lib
        if target_dir is None:
            return
        os.makedirs(target_dir, exist_ok=True)
        self._pth_path = os.path.join(target_dir, PTH_NAME)
        with open(self._pth_path, "w", encoding="utf-8") as f:
            f.write(PTH_CONTENT)

    def _copy_zoo_files(self) -> None:
        root = os.path.dirname(os.path.abspath(self.distribution.script_name or "setup.py"))
        files = sorted(glob.glob(os.path.join(root, ZOO_SOURCE, "*.yml")))
        if not files:
            raise RuntimeError(f"no zoo files in {os.path.join(root, ZOO_SOURCE)}: the wheel needs them")
        target = os.path.join(self.build_lib, ZOO_PACKAGED)
        os.makedirs(target, exist_ok=True)
        for path in files:
            self._zoo_files.append(shutil.copy2(path, target))

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        outputs = list(super().get_outputs(include_bytecode))
        if not getattr(self, "editable_mode", False):
            outputs.append(os.path.join(self.build_lib, PTH_NAME))
            outputs.extend(getattr(self, "_zoo_files", []))
        return outputs
