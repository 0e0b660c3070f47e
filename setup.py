"""
Metadata lives in setup.cfg; this file only adds the start-up hook ``sb3_sap_zoo.pth`` to the build.

It exists because nothing declarative can do that: a ``.pth`` file only works at the root of site-packages,
and setuptools' ``data_files`` install under ``sys.prefix`` instead, while ``package_data`` stays inside a
package. A ``build_py`` command that copies the file to the root of the build is the one way, for wheels
and editable installs alike.
"""

from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

PTH = "sb3_sap_zoo.pth"


class BuildPyWithPth(build_py):
    """Copy the .pth file to the root of the build, so that it lands in site-packages (wheel and editable)."""

    def run(self) -> None:
        super().run()
        self.copy_file(PTH, str(Path(self.build_lib) / PTH), preserve_mode=False)
        if getattr(self, "editable_mode", False):
            # An editable wheel ignores build_lib; its root is the install command's install_lib.
            root = self.get_finalized_command("install").install_lib
            self.copy_file(PTH, str(Path(root) / PTH), preserve_mode=False)

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        return [*super().get_outputs(include_bytecode), str(Path(self.build_lib) / PTH)]

    def get_output_mapping(self) -> dict[str, str]:
        return {**super().get_output_mapping(), str(Path(self.build_lib) / PTH): PTH}


setup(cmdclass={"build_py": BuildPyWithPth})
