"""preshape: mesh node relocation to a target density by pre-shape calculus.

Public API::

    from preshape_cli import optimize, read_mesh, write_result
    result = optimize("in.msh", target="2 + cos(5*x)")
    write_result("out.vtu", result)
"""

__version__ = "0.1.0"

__all__ = [
    "ExpressionTarget",
    "OptimizeResult",
    "Options",
    "PreshapeError",
    "optimize",
    "read_mesh",
    "write_result",
]


def __getattr__(name):
    # Lazy imports keep `preshape --help` from loading numpy/scipy/meshio.
    if name in ("optimize", "write_result"):
        from . import api

        return getattr(api, name)
    if name == "read_mesh":
        from .mesh_io import read_mesh

        return read_mesh
    if name in ("Options", "OptimizeResult"):
        from . import descent as module

        return getattr(module, name)
    if name == "ExpressionTarget":
        from .density import ExpressionTarget

        return ExpressionTarget
    if name == "PreshapeError":
        from .errors import PreshapeError

        return PreshapeError
    raise AttributeError(name)
