"""Open3D imported without loading its Plotly helpers, and so Dash, until they are used.

``import open3d`` imports ``open3d.visualization.draw_plotly``, which imports Dash, a web framework: 0.30 s of
Open3D's 0.71 s import here (``python -X importtime``), paid by every command. Nothing in this project draws
with Plotly, so ``defer_plotly_helpers()``, called before the first ``import open3d`` (by ``scenes`` and
``fusion``, the packages that import it), puts a stand-in for that module in ``sys.modules``: each of its
functions (``get_plotly_fig``, ``draw_plotly``, ``draw_plotly_server``, which Open3D re-exports from
``open3d.visualization``) loads the real module when first called and calls it. Once Open3D is imported it
does nothing.
"""
from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
import types
from collections.abc import Callable
from typing import Any

MODULE = "open3d.visualization.draw_plotly"
FUNCTIONS = ("get_plotly_fig", "draw_plotly", "draw_plotly_server")
_real: types.ModuleType | None = None


def defer_plotly_helpers() -> None:
    """Put the stand-in in place if Open3D has not been imported yet."""
    if "open3d" in sys.modules or MODULE in sys.modules:
        return
    stand_in = types.ModuleType(MODULE, "Open3D's Plotly helpers, loaded when first called "
                                        "(scenes.open3d_import)")
    for name in FUNCTIONS:
        setattr(stand_in, name, _deferred(name))
    sys.modules[MODULE] = stand_in


def _deferred(name: str) -> Callable[..., Any]:
    def call(*args: Any, **kwargs: Any) -> Any:
        return getattr(_load(), name)(*args, **kwargs)

    call.__name__ = call.__qualname__ = name
    call.__doc__ = f"Open3D's ``{MODULE}.{name}``, loaded on this first call (scenes.open3d_import)."
    return call


def _load() -> types.ModuleType:
    """The real module, executed once under its own name in place of the stand-in."""
    global _real
    if _real is None:
        import open3d.visualization

        spec = importlib.machinery.PathFinder.find_spec(MODULE, open3d.visualization.__path__)
        if spec is None or spec.loader is None:
            raise ImportError(f"{MODULE} is not in this Open3D")
        module = importlib.util.module_from_spec(spec)
        sys.modules[MODULE] = module
        spec.loader.exec_module(module)
        _real = module
    return _real
