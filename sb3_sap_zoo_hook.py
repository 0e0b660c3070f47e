"""Start-up hook of sb3-sap, run from ``sb3_sap_zoo.pth``: registers SAP with rl-zoo3 when it is imported.

It imports nothing heavy (no torch, no rl-zoo3): it only puts a finder on ``sys.meta_path`` that waits for
``import rl_zoo3``, lets it finish, then calls :func:`sb3_sap.zoo.register`. A process that never imports
rl-zoo3 pays for this file alone. Set ``SB3_SAP_NO_ZOO_HOOK=1`` to turn it off.
"""

import os
import sys


class _RlZooFinder:
    """A meta path finder that never finds anything itself: it wraps the loader of ``rl_zoo3``."""

    @classmethod
    def find_spec(cls, fullname, path=None, target=None):
        if fullname != "rl_zoo3":
            return None
        sys.meta_path.remove(cls)
        from importlib.util import find_spec

        spec = find_spec(fullname)
        if spec is None or spec.loader is None:
            return spec
        exec_module = spec.loader.exec_module

        def exec_then_register(module):
            exec_module(module)
            from sb3_sap.zoo import register

            register()

        spec.loader.exec_module = exec_then_register
        return spec


def install() -> None:
    if os.environ.get("SB3_SAP_NO_ZOO_HOOK") or "rl_zoo3" in sys.modules or _RlZooFinder in sys.meta_path:
        return
    sys.meta_path.insert(0, _RlZooFinder)


install()
