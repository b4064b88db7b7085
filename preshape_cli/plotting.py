"""Off-screen pictures of meshes and iteration logs with pyvista (no display needed).

pyvista and vtk are imported inside the functions only, so that importing this
module (and starting the CLI) stays fast and works without them. Images are
rendered to a temporary file beside the target and renamed onto it when complete.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .errors import InputError, MeshError, OutputError
from .files import atomic_output, check_output_file
from .geometry import is_planar
from .mesh_io import MeshFile
from .mesh_quality import top_simplices

#: Image formats pyvista's screenshot writes.
IMAGE_FORMATS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")

#: Default window size (width, height) in pixels.
DEFAULT_SIZE = (1024, 768)

DEFAULT_FIELD = "density_ratio"


def _pyvista():
    """Import pyvista for off-screen rendering, with vtk's warnings switched off."""
    os.environ["PYVISTA_OFF_SCREEN"] = "true"
    try:
        import pyvista as pv
        import vtk
    except ImportError as error:
        raise InputError(f"plotting needs pyvista ({error}), install it with"
                         " pip install 'preshape[plot]'") from None
    vtk.vtkObject.GlobalWarningDisplayOff()
    try:
        vtk.vtkLogger.SetStderrVerbosity(vtk.vtkLogger.VERBOSITY_OFF)
    except AttributeError:  # vtk built without vtkLogger
        pass
    pv.OFF_SCREEN = True
    return pv


def _check_output(out_path: str | os.PathLike) -> Path:
    out = Path(out_path)
    if out.suffix.lower() not in IMAGE_FORMATS:
        raise OutputError(f"{out}: unknown image format {out.suffix or '(no extension)'!r},"
                          f" use one of {' '.join(IMAGE_FORMATS)}")
    return check_output_file(out, "the image")


def _window_size(size) -> list[int]:
    width, height = (int(v) for v in (size if size is not None else DEFAULT_SIZE))
    if width < 16 or height < 16 or width > 8192 or height > 8192:
        raise InputError(f"image size {width}x{height} is out of range, use 16 to 8192 pixels")
    return [width, height]


def _screenshot(plotter, out: Path) -> None:
    """Render ``plotter`` to ``out`` atomically, then close it."""
    try:
        with atomic_output(out.resolve(), out.suffix.lower()) as tmp:
            try:
                plotter.screenshot(str(tmp))
            except OSError:
                raise
            except Exception as error:  # vtk/PIL failures
                raise OutputError(f"{out}: rendering failed ({error})") from None
    finally:
        plotter.close()


def field_names(mesh: MeshFile) -> list[str]:
    """Names of the cell and point fields of ``mesh`` (cell fields first), unique."""
    return list(dict.fromkeys([*mesh.cell_data, *mesh.point_data]))


#: Cell fields ``--field region`` stands for, the first the mesh has.
REGION_FIELDS = ("medit:ref", "gmsh:physical", "su2:tag", "gmsh:geometrical")


def _field_values(mesh: MeshFile, name: str, blocks: list[int]) -> tuple[np.ndarray, str]:
    """Values of field ``name`` on the plotted cells (or points) and 'cell' or 'point'.
    ``region`` (unless the mesh has a field of that name) is the first tag field of
    :data:`REGION_FIELDS` the mesh has."""
    if name == "region" and name not in mesh.cell_data and name not in mesh.point_data:
        name = next((f for f in REGION_FIELDS if f in mesh.cell_data), None)
        if name is None:
            raise InputError(f"--field region needs a tag field ({', '.join(REGION_FIELDS)}),"
                             " the mesh has none")
    if name in mesh.cell_data:
        arrays = mesh.cell_data[name]
        values, where = np.concatenate([np.asarray(arrays[i]) for i in blocks]), "cell"
    elif name in mesh.point_data:
        values, where = np.asarray(mesh.point_data[name]), "point"
    else:
        names = ", ".join(field_names(mesh)) or "none"
        raise InputError(f"field {name!r} does not exist (fields: {names}), use one of them")
    values = np.asarray(values, dtype=float)
    if values.ndim > 1:  # vectors and tensors: their magnitude
        values = np.linalg.norm(values.reshape(len(values), -1), axis=1)
    return values, where


def is_ratio(field: str) -> bool:
    """Whether ``field`` is a ratio or a size, shown on a log scale by default."""
    return field.endswith(("ratio", "size", "density", "target")) or field == "g"


def colour_scale(field: str, values: np.ndarray, value_range: tuple[float, float] | None = None,
                 log_scale: bool | None = None) -> tuple[list[float] | None, bool]:
    """The colour bar limits [lo, hi] and whether it is logarithmic, for ``values``
    (NaN ignored) of ``field``: ``value_range`` if given, else the data's min and max.
    The scale is logarithmic when ``log_scale`` says so, or by default for positive
    ratios and sizes (:func:`is_ratio`); a log scale needs lo > 0. Limits are None
    when no value is finite."""
    finite = values[np.isfinite(values)]
    if value_range is not None:
        lo, hi = (float(v) for v in value_range)
        if not lo < hi:
            raise InputError(f"--range {lo:g} {hi:g}: the low end must be below the high end")
    elif not finite.size:
        return None, False
    else:
        lo, hi = float(finite.min()), float(finite.max())
        if lo == hi:  # one value: a small band around it
            pad = max(abs(lo) * 1e-3, 1e-12)
            lo, hi = lo - pad, hi + pad
    if log_scale is None:
        log_scale = is_ratio(field) and lo > 0
    elif log_scale and lo <= 0:
        raise InputError(f"a log scale needs values > 0 ({field} goes down to {lo:g}),"
                         " give --range with a positive low end or --no-log-scale")
    return [lo, hi], bool(log_scale)


def _plotted_blocks(mesh: MeshFile, field: str | None, cell_type: str, blocks: list[int]
                    ) -> tuple[str, list[int]]:
    """The cell type and blocks to draw: the top-dimensional simplices, or, for a cell
    field that is NaN on all of them (a surface tracked in a hold-all), the simplices of
    the highest dimension where it has values (the tracked part)."""
    if field is None or field not in mesh.cell_data:
        return cell_type, blocks
    arrays = mesh.cell_data[field]
    finite = [i for i, (t, _) in enumerate(mesh.blocks)
              if t in ("line", "triangle", "tetra") and len(arrays[i])
              and np.isfinite(np.asarray(arrays[i], dtype=float)).any()]
    if not finite or any(i in blocks for i in finite):
        return cell_type, blocks
    order = {"line": 1, "triangle": 2, "tetra": 3}
    top = max((mesh.blocks[i][0] for i in finite), key=order.get)
    return top, [i for i in finite if mesh.blocks[i][0] == top]


def plot_mesh(mesh: MeshFile, out_path: str | os.PathLike, field: str | None = None,
              show_edges: bool = True, size: tuple[int, int] | None = None,
              value_range: tuple[float, float] | None = None,
              log_scale: bool | None = None,
              zoom: tuple[float, float, float, float] | None = None) -> str | None:
    """Render the top-dimensional simplices of ``mesh`` to an image file.

    ``field`` names a cell or point field to colour by (default ``density_ratio`` when
    it is cell data, else a plain colour); for a surface tracked in a hold-all only the
    tracked part (where the field has values) is drawn. The colour bar is titled with
    the field and spans ``value_range`` or the data, on a log scale for ratios and sizes
    unless ``log_scale`` says otherwise (:func:`colour_scale`). Planar meshes are seen
    from above, surface meshes from an isometric camera, tetrahedral meshes cut in half
    through their centre (the cells behind the cut are kept whole). ``zoom`` (x0, x1,
    y0, y1) shows that window of a planar mesh. ``field="region"`` colours by the tag
    field (:data:`REGION_FIELDS`). Returns the field used.
    """
    out = _check_output(out_path)
    window = _window_size(size)
    top = top_simplices(mesh)
    if top is None:
        found = ", ".join(f"{n} {t}" for t, n in mesh.cell_counts().items()) or "no cells"
        where = f"{mesh.path}: " if mesh.path else ""
        raise MeshError(f"{where}mesh has no simplices to plot ({found}),"
                        " give a mesh with lines, triangles or tetrahedra")
    cell_type, blocks = top
    if field is None and DEFAULT_FIELD in mesh.cell_data:
        field = DEFAULT_FIELD
    values = where = None
    if field is not None:
        cell_type, blocks = _plotted_blocks(mesh, field, cell_type, blocks)
        values, where = _field_values(mesh, field, blocks)
        clim, log = colour_scale(field, values, value_range, log_scale)

    pv = _pyvista()
    vtk_type = {"line": pv.CellType.LINE, "triangle": pv.CellType.TRIANGLE,
                "tetra": pv.CellType.TETRA}[cell_type]
    points = np.zeros((len(mesh.points), 3))
    points[:, : mesh.points.shape[1]] = mesh.points
    cells = np.concatenate([mesh.blocks[i][1] for i in blocks])
    grid = pv.UnstructuredGrid({vtk_type: cells}, points)
    if values is not None:
        (grid.cell_data if where == "cell" else grid.point_data)[field] = values
    flat = is_planar(points)

    shown = grid
    if cell_type == "tetra":
        clipped = grid.clip(normal=(1.0, 1.0, 1.0), origin=grid.center, crinkle=True)
        shown = clipped if clipped.n_cells else grid

    plotter = pv.Plotter(off_screen=True, window_size=window)
    plotter.set_background("white")
    kwargs = dict(show_edges=show_edges, edge_color="#303030", line_width=1.0)
    if cell_type == "line":
        kwargs = dict(line_width=2.0)
    if values is None:
        plotter.add_mesh(shown, color="#9db8d9" if cell_type != "line" else "#1f4e8c",
                         **kwargs)
    else:
        cmap = "viridis"
        if field.endswith("ratio") and clim is not None and clim[0] < 1 < clim[1]:
            cmap = "coolwarm"  # a ratio around 1: diverging colours
        elif field == "region":
            cmap = "tab10"
        plotter.add_mesh(shown, scalars=field,
                         preference="cell" if where == "cell" else "point", cmap=cmap,
                         clim=clim, log_scale=log, nan_color="lightgrey",
                         scalar_bar_args=dict(title=field, color="black", vertical=True,
                                              position_x=0.86, position_y=0.1,
                                              width=0.05, height=0.8, fmt="%.3g",
                                              n_labels=5),
                         **kwargs)
        plotter.add_text(field, position="upper_left", font_size=10, color="black")
    if zoom is not None and not flat:
        plotter.close()
        raise InputError("--zoom is for planar meshes (seen from above)")
    if flat:
        plotter.view_xy()
        shown_points = points
        if zoom is not None:
            x0, x1, y0, y1 = (float(v) for v in zoom)
            if not (x0 < x1 and y0 < y1):
                plotter.close()
                raise InputError(f"--zoom {x0:g} {x1:g} {y0:g} {y1:g}: give x0 < x1 and"
                                 " y0 < y1")
            shown_points = np.array([[x0, y0, points[0, 2]], [x1, y1, points[0, 2]]])
        _fit_planar(plotter, shown_points, window, 0.8 if values is not None else 1.0,
                    margin=1.0 if zoom is not None else 1.05)
    else:
        plotter.view_isometric()
        plotter.reset_camera()
        plotter.camera.zoom(1.3 if values is None else 1.1)
    _screenshot(plotter, out)
    return field


def _fit_planar(plotter, points: np.ndarray, window: list[int], usable: float,
                margin: float = 1.05) -> None:
    """Show the whole xy extent of ``points`` (N, 3) seen from above, with a 5% margin,
    centred in the left ``usable`` fraction of the image (the colour bar takes the
    rest): a parallel projection scaled to the tighter of width and height, so that tall
    or wide domains are not cropped."""
    low, high = points[:, :2].min(axis=0), points[:, :2].max(axis=0)
    half = np.maximum((high - low) / 2, 1e-12 * max(float(np.max(high - low)), 1.0))
    aspect = window[0] / window[1]
    scale = margin * max(half[1], half[0] / (aspect * usable))  # half the visible height
    centre = (low + high) / 2
    shift = (1 - usable) * aspect * scale  # the view's centre right of the mesh's
    camera = plotter.camera
    camera.parallel_projection = True
    z = float(points[:, 2].mean())
    camera.focal_point = (centre[0] + shift, centre[1], z)
    camera.position = (centre[0] + shift, centre[1], z + 10 * max(scale, 1e-12))
    camera.up = (0.0, 1.0, 0.0)
    camera.parallel_scale = scale
    plotter.renderer.ResetCameraClippingRange()


def _log_series(records: list[dict], key: str) -> tuple[np.ndarray, np.ndarray]:
    """Iterations and positive finite values of ``key`` (log axes cannot show others)."""
    x = np.array([r.get("iteration", i) if r.get("iteration") is not None else i
                  for i, r in enumerate(records)], dtype=float)
    y = np.array([r.get(key) if r.get(key) is not None else np.nan for r in records],
                 dtype=float)
    keep = np.isfinite(y) & (y > 0) & np.isfinite(x)
    return x[keep], y[keep]


def read_log_records(log_path: str | os.PathLike) -> list[dict]:
    """Read a preshape log (.jsonl or .csv), raising InputError when it cannot be used."""
    from .records import read_log

    path = Path(log_path)
    if not path.is_file():
        raise InputError(f"{path}: no such log file, check the path")
    try:
        records = read_log(path)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, ValueError) as error:
        raise InputError(f"{path}: not a readable preshape log ({error}),"
                         " give the .jsonl or .csv written by optimize --log") from None
    if not records or not all(isinstance(r, dict) for r in records):
        raise InputError(f"{path}: the log has no records, run optimize with --log first")
    if not any("J" in r for r in records):
        raise InputError(f"{path}: the log has no J column, give a log written by"
                         " optimize --log")
    return records


def plot_log(log_path: str | os.PathLike, out_path: str | os.PathLike,
             size: tuple[int, int] | None = None) -> int:
    """Plot J and grad_norm (||U||) against the iteration on log y axes.

    Returns the number of records plotted.
    """
    out = _check_output(out_path)
    window = _window_size(size)
    records = read_log_records(log_path)
    series = {key: _log_series(records, key) for key in ("J", "grad_norm")}
    if not any(len(x) for x, _ in series.values()):
        raise InputError(f"{log_path}: no positive finite J or grad_norm values to plot")

    pv = _pyvista()
    chart = pv.Chart2D(x_label="iteration", y_label="J, grad_norm")
    colours = {"J": "#1f4e8c", "grad_norm": "#c0392b"}
    for key, (x, y) in series.items():
        if len(x) == 1:  # a single point: a line needs two
            chart.scatter(x, y, color=colours[key], label=key, size=8)
        elif len(x):
            chart.line(x, y, color=colours[key], width=2.0, label=key)
    chart.y_axis.log_scale = True
    chart.title = f"{Path(log_path).name}: {len(records)} records"
    plotter = pv.Plotter(off_screen=True, window_size=window)
    plotter.set_background("white")
    plotter.add_chart(chart)
    _screenshot(plotter, out)
    return len(records)
