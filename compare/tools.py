"""The tools of the comparison, each called the same way.

Every runner takes the input mesh as points (N, d) and simplices (M, d+1) (the
nodes the cells reference, numbered 0..N-1), the target expression q and its
settings, and returns a :class:`Run`: the output points (N, d) in the input's node
numbering, the output cells (M', d+1) in the input's cell order when the tool kept
the connectivity (else as the tool left them), the wall time of the relocation
itself and a short note (iterations, convergence).

preshape is run through its CLI, as a user runs it; gmsh, mmg (mmgpy) and MFEM
TMOP (PyMFEM) in-process through their Python APIs. gmsh, mmgpy and mfem are
imported inside the runners, so that this module imports without them.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import meshio
import numpy as np
from scipy.spatial import cKDTree

from .judge import boundary_facets, evaluate, mean_edge_length, signed_volumes


@dataclass
class Run:
    """What a tool returned: points (N, d), cells (M, d+1), seconds, a note."""

    points: np.ndarray
    cells: np.ndarray
    seconds: float
    note: str = ""


def write_mesh(path, points: np.ndarray, cells: np.ndarray) -> None:
    """Write points (N, d) and simplices (triangles or tetrahedra) as a mesh file (z = 0
    added in 2D)."""
    d = points.shape[1]
    xyz = np.zeros((len(points), 3))
    xyz[:, :d] = points
    meshio.write(path, meshio.Mesh(xyz, [(cell_kind(cells), cells)]))


def cell_kind(cells: np.ndarray) -> str:
    """meshio's name of simplices (M, 3) or (M, 4): 'triangle' or 'tetra'."""
    return "triangle" if cells.shape[1] == 3 else "tetra"


def in_input_order(cells0: np.ndarray, cells: np.ndarray) -> np.ndarray | None:
    """cells (M, d+1) put in the order of cells0, if both hold the same simplices.

    Simplices are compared as sets of node indices (a tool may renumber the cells or
    rotate a cell's vertices); returns None when the sets of simplices differ (the
    tool changed the connectivity).
    """
    if cells.shape != cells0.shape:
        return None
    key0 = np.sort(cells0, axis=1)
    key = np.sort(cells, axis=1)
    if not np.array_equal(key0[np.lexsort(key0.T[::-1])], key[np.lexsort(key.T[::-1])]):
        return None
    return cells0.copy()  # the same simplices: the input's order and vertex order


# ---------------------------------------------------------------- preshape

def run_preshape(points, cells, target: str, options: list[str], workdir: Path) -> Run:
    """``python -m preshape_cli optimize IN OUT --target T OPTIONS --json``.

    The time is that of the whole command (interpreter start, reading, writing).
    """
    workdir.mkdir(parents=True, exist_ok=True)
    in_path, out_path = workdir / "in.vtu", workdir / "preshape_out.vtu"
    write_mesh(in_path, points, cells)
    command = [sys.executable, "-m", "preshape_cli", "optimize", str(in_path), str(out_path),
               "--target", target, "--json", *options]
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if done.returncode not in (0, 6):  # 6: iteration cap reached, a result all the same
        raise RuntimeError(f"preshape failed ({done.returncode}): {done.stderr[-2000:]}")
    note = f"exit {done.returncode}"
    for line in done.stdout.splitlines():
        if line.startswith("{"):
            summary = json.loads(line)
            note = f"{summary['iterations']} it., stop: {summary['stop_reason']}"
    out = meshio.read(out_path)
    d = points.shape[1]
    kind = "triangle" if d == 2 else "tetra"
    out_cells = np.concatenate([c.data for c in out.cells if c.type == kind])
    return Run(np.asarray(out.points[:, :d], float), out_cells.astype(np.int64), seconds, note)


def run_preshape_repair(points, cells, workdir: Path, options: tuple[str, ...] = ()) -> Run:
    """``python -m preshape_cli repair IN OUT --json OPTIONS``.

    Exit codes 0 (no cell left folded) and 4 (folds left, OUT written all the same)
    give a result; the note has the iterations, the stop reason and the folded cells
    before and after as preshape counts them. The time is the whole command's.
    """
    workdir.mkdir(parents=True, exist_ok=True)
    in_path = workdir / "in.vtu"
    out_path = workdir / f"preshape_repair{'_'.join(('',) + options).replace('-', '')}.vtu"
    write_mesh(in_path, points, cells)
    command = [sys.executable, "-m", "preshape_cli", "repair", str(in_path), str(out_path),
               "--json", "-q", *options]
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if done.returncode not in (0, 4, 6) or not out_path.exists():
        raise RuntimeError(f"preshape repair failed ({done.returncode}): "
                           f"{done.stderr.strip()[-300:]}")
    note = f"exit {done.returncode}"
    for line in done.stdout.splitlines():
        if line.startswith("{"):
            summary = json.loads(line)
            note = (f"exit {done.returncode}; {summary['iterations']} it., stop: "
                    f"{summary['stop_reason']}")
    out = meshio.read(out_path)
    out_cells = np.concatenate([c.data for c in out.cells if c.type == cell_kind(cells)])
    d = points.shape[1]
    return Run(np.asarray(out.points[:, :d], float), out_cells.astype(np.int64), seconds, note)


# ---------------------------------------------------------------- gmsh

def run_gmsh(points, cells, method: str, passes: int, crease: float = np.pi / 4,
             force: bool = False) -> Run:
    """gmsh.model.mesh.optimize(method, force=force, niter=passes) on the imported mesh.

    2D: the triangles go into one discrete surface, then classifySurfaces (boundary
    kept, curves split at corners sharper than 30 degrees) and createGeometry
    recreate curves and a parametrised surface (without them the 2D optimizers move
    nothing). 3D: classifySurfaces stops with "Wrong topology of boundary mesh for
    parametrization" on a volume mesh, so the boundary triangles go into a discrete
    surface that bounds the discrete volume of the tetrahedra; the nodes on it are
    the surface's, which the volume optimizers do not move. A standalone surface
    (triangles in 3D) is imported as in 2D: classifySurfaces splits it into patches
    at creases sharper than 45 degrees. ``crease``: classifySurfaces' angle (a
    folded triangle's normal is turned by 180 degrees from its neighbours', so the
    default splits a folded planar mesh into many surfaces, on which createGeometry
    fails; 2 pi keeps one surface). ``force``: optimize's force argument (without it
    the default tet optimizer and Netgen skip a discrete volume and move nothing).
    """
    import gmsh

    d, k = points.shape[1], cells.shape[1] - 1
    n = len(points)
    xyz = np.zeros((n, 3))
    xyz[:, :d] = points
    gmsh.initialize(interruptible=False)
    try:
        gmsh.option.setNumber("General.Verbosity", 1)
        gmsh.option.setNumber("Mesh.Renumber", 0)  # else optimize renumbers the nodes
        gmsh.model.add("imported")
        if k == 2:
            surface = gmsh.model.addDiscreteEntity(2)
            gmsh.model.mesh.addNodes(2, surface, np.arange(1, n + 1), xyz.ravel())
            gmsh.model.mesh.addElementsByType(surface, 2, [], (cells + 1).ravel())
            gmsh.model.mesh.classifySurfaces(crease, True, False, np.pi / 6)
            gmsh.model.mesh.createGeometry()
            element_type = 2
        else:
            facets = boundary_facets(cells)
            on_boundary = np.unique(facets)
            inner = np.setdiff1d(np.arange(n), on_boundary)
            surface = gmsh.model.addDiscreteEntity(2)
            volume = gmsh.model.addDiscreteEntity(3, -1, [surface])
            gmsh.model.mesh.addNodes(2, surface, on_boundary + 1, xyz[on_boundary].ravel())
            gmsh.model.mesh.addNodes(3, volume, inner + 1, xyz[inner].ravel())
            gmsh.model.mesh.addElementsByType(surface, 2, [], (facets + 1).ravel())
            gmsh.model.mesh.addElementsByType(volume, 4, [], (cells + 1).ravel())
            element_type = 4
        # createGeometry may renumber the nodes: map the tags back by position
        tags, coords, _ = gmsh.model.mesh.getNodes()
        distance, index = cKDTree(xyz).query(coords.reshape(-1, 3))
        if len(tags) != n or distance.max() > 0 or len(np.unique(index)) != n:
            raise RuntimeError("gmsh changed the nodes before optimizing")
        node_of_tag = np.zeros(int(tags.max()) + 1, np.int64)
        node_of_tag[tags.astype(np.int64)] = index
        start = time.perf_counter()
        gmsh.model.mesh.optimize(method, force=force, niter=passes)
        seconds = time.perf_counter() - start
        tags, coords, _ = gmsh.model.mesh.getNodes()
        _, element_nodes = gmsh.model.mesh.getElementsByType(element_type)
    finally:
        gmsh.finalize()
    tags = tags.astype(np.int64)
    if len(tags) != n or tags.max() >= len(node_of_tag):
        return Run(points.copy(), np.zeros((0, k + 1), np.int64), seconds,
                   f"{len(tags)} nodes after optimizing")
    out_points = np.zeros((n, d))
    out_points[node_of_tag[tags]] = coords.reshape(-1, 3)[:, :d]
    out_cells = node_of_tag[element_nodes.astype(np.int64)].reshape(-1, k + 1)
    ordered = in_input_order(cells, out_cells)
    return Run(out_points, out_cells if ordered is None else ordered, seconds)


# ---------------------------------------------------------------- mmg

def mmg_size_map(points, cells, target: str) -> np.ndarray:
    """Nodal sizes h (N,) with h ~ q^(-1/d), scaled so that mean(h) = the input's mean
    edge length (one cell of the target density has the size of a mean input cell)."""
    d = points.shape[1]
    h = evaluate(target, points) ** (-1.0 / d)
    return h * mean_edge_length(points, cells) / h.mean()


def run_mmg(points, cells, target: str, passes: int) -> Run:
    """mmg2d / mmg3d / mmgs (a standalone surface) move-only (noinsert=1, noswap=1)
    through mmgpy, ``passes`` times, each pass with the size map re-evaluated at the
    current nodes."""
    import mmgpy

    d, k = points.shape[1], cells.shape[1] - 1
    mesh_class = mmgpy.MmgMesh2D if d == 2 else mmgpy.MmgMesh3D if k == 3 else mmgpy.MmgMeshS
    current, current_cells = np.ascontiguousarray(points, float), cells
    seconds = 0.0
    for _ in range(passes):
        mesh = mesh_class(current, np.ascontiguousarray(current_cells, dtype=np.int32))
        h = mmg_size_map(current, current_cells, target)
        mesh.set_field("metric", np.ascontiguousarray(h[:, None]))
        start = time.perf_counter()
        mesh.remesh(noinsert=1, noswap=1, verbose=-1)
        seconds += time.perf_counter() - start
        current = np.ascontiguousarray(np.asarray(mesh.get_vertices())[:, :d], float)
        current_cells = np.asarray(
            mesh.get_triangles() if k == 2 else mesh.get_tetrahedra(), np.int64)
        if len(current) != len(points):
            return Run(points.copy(), current_cells, seconds, f"{len(current)} nodes")
    ordered = in_input_order(cells, current_cells)
    return Run(current, current_cells if ordered is None else ordered, seconds)


# ---------------------------------------------------------------- MFEM TMOP

#: metric ids used in 3D for the 2D ones of the comparison (the same formulas in 3D)
TMOP_3D = {2: 303, 7: 321, 80: 332, 94: 338}


def tmop_sizes(points, cells, target: str) -> np.ndarray:
    """Target cell volumes at the nodes (N,): A*(x) = c / q(x), with c such that the
    targets at the cell centroids tile the domain, sum_C A*(x_C) = sum_C |C|."""
    volume = np.abs(signed_volumes(points, cells))
    c = volume.sum() / np.sum(1.0 / evaluate(target, points[cells].mean(axis=1)))
    return c / evaluate(target, points)


def tmop_mesh(points, cells, fix_orientation: bool = True):
    """An MFEM mesh of the simplices with P1 nodes (every boundary facet attribute 1):
    (mesh, its H1 collection, the vector space ordered by nodes, the node positions
    x as a GridFunction). fix_orientation: MFEM renumbers cells of negative det J
    (which would hide the folded cells from an untangler)."""
    import mfem.ser as mfem

    d = points.shape[1]
    facets = boundary_facets(cells)
    mesh = mfem.Mesh(d, len(points), len(cells), len(facets), d)
    add_cell = mesh.AddTriangle if d == 2 else mesh.AddTet
    add_facet = mesh.AddBdrSegment if d == 2 else mesh.AddBdrTriangle
    for p in points:
        mesh.AddVertex([float(v) for v in p])
    for c in cells:
        add_cell([int(v) for v in c], 1)
    for f in facets:
        add_facet([int(v) for v in f], 1)
    if d == 2:
        mesh.FinalizeTriMesh(1, 0, fix_orientation)
    else:
        mesh.FinalizeTetMesh(1, 0, fix_orientation)
    fec = mfem.H1_FECollection(1, d)
    fes = mfem.FiniteElementSpace(mesh, fec, d)  # ordering by nodes: x..., y..., z...
    mesh.SetNodalFESpace(fes)
    x = mfem.GridFunction(fes)
    mesh.SetNodalGridFunction(x)
    x.SetTrueVector()
    x.SetFromTrueVector()
    return mesh, fec, fes, x


def tmop_newton(fes, integrator, rules, geometry, quad_order: int, max_iter: int,
                min_det=None):
    """The nonlinear form of ``integrator`` with every boundary node fixed and its TMOP
    Newton solver (MINRES inside, relative tolerance 1e-10, at most ``max_iter``
    iterations; ``min_det`` a ``doublep`` the untangling metrics share): form, solver and
    the linear solver (kept alive by the caller, as PyMFEM needs)."""
    import mfem.ser as mfem

    tmop = mfem.tmop
    form = mfem.NonlinearForm(fes)
    form.AddDomainIntegrator(integrator)
    form.SetEssentialBC(mfem.intArray([1]))  # every boundary node fixed
    linear = mfem.MINRESSolver()
    linear.SetMaxIter(100)
    linear.SetRelTol(1e-12)
    linear.SetAbsTol(0.0)
    linear.SetPrintLevel(-1)
    solver = tmop.TMOPNewtonSolver(rules.Get(geometry, quad_order), 0)
    solver.SetIntegrationRules(rules, quad_order)
    solver.SetPreconditioner(linear)
    solver.SetMaxIter(max_iter)
    solver.SetRelTol(1e-10)
    solver.SetAbsTol(0.0)
    solver.SetPrintLevel(-1)
    if min_det is not None:
        solver.SetMinDetPtr(min_det.cast())
    solver.SetOperator(form)
    return form, solver, linear


def run_tmop(points, cells, target: str, metric_id: int, gamma: float | None = None,
             max_iter: int = 200, quad_order: int | None = None) -> Run:
    """MFEM TMOP (PyMFEM's mfem.ser), boundary fixed, P1 nodes, Newton + MINRES.

    metric_id is the 2D id (2: shape; 7, 80, 94: shape and size); in 3D the
    matching 3D metric of :data:`TMOP_3D` is used. Shape only: target
    IDEAL_SHAPE_UNIT_SIZE. With size: DiscreteAdaptTC(IDEAL_SHAPE_GIVEN_SIZE) with the
    nodal target volumes of :func:`tmop_sizes`, carried to the moving nodes by
    AdvectorCG (this wheel has no GSLIB). Calls as in MFEM's
    miniapps/meshing/mesh-optimizer.cpp and PyMFEM's test/test_tmop.py. Gauss-Lobatto
    rules of order quad_order, by default 4 in 2D and 2 in 3D (on the cube order 2
    gave the same J0/J as 4 in half the time).
    """
    import mfem.ser as mfem

    tmop = mfem.tmop
    d = points.shape[1]
    if quad_order is None:
        quad_order = 4 if d == 2 else 2
    mesh, fec, fes, x = tmop_mesh(points, cells)
    x0 = mfem.GridFunction(fes)
    x0.Assign(x)

    mid = metric_id if d == 2 else TMOP_3D[metric_id]
    metric_class = getattr(tmop, f"TMOP_Metric_{mid:03d}")
    metric = metric_class(gamma) if gamma is not None else metric_class()
    keep = []  # objects the C++ side refers to must outlive the solve
    if metric_id == 2:
        target_c = tmop.TargetConstructor(tmop.TargetConstructor.IDEAL_SHAPE_UNIT_SIZE)
    else:
        target_c = tmop.DiscreteAdaptTC(tmop.TargetConstructor.IDEAL_SHAPE_GIVEN_SIZE)
        advector = tmop.AdvectorCG()
        target_c.SetAdaptivityEvaluator(advector)
        size_fes = mfem.FiniteElementSpace(mesh, fec)
        size = mfem.GridFunction(size_fes)
        size.GetDataArray()[:] = tmop_sizes(points, cells, target)
        target_c.SetSerialDiscreteTargetSize(size)
        keep += [advector, size_fes, size]
    target_c.SetNodes(x0)
    integrator = tmop.TMOP_Integrator(metric, target_c)
    rules = mfem.IntegrationRules(0, mfem.Quadrature1D.GaussLobatto)
    integrator.SetIntegrationRules(rules, quad_order)
    form, solver, linear = tmop_newton(fes, integrator, rules,
                                       fes.GetFE(0).GetGeomType(), quad_order, max_iter)
    energy0 = form.GetGridFunctionEnergy(x)
    start = time.perf_counter()
    solver.Mult(mfem.Vector(0), x.GetTrueVector())
    seconds = time.perf_counter() - start
    x.SetFromTrueVector()
    energy = form.GetGridFunctionEnergy(x)
    out = x.GetDataArray().reshape(d, -1).T.copy()
    state = "converged" if solver.GetConverged() else "not converged"
    note = (f"metric {mid}" + (f", γ {gamma}" if gamma is not None else "")
            + f"; Newton {solver.GetNumIterations()} it., {state}; "
            f"TMOP energy {energy0:.3g} -> {energy:.3g}")
    del keep
    return Run(out, cells.copy(), seconds, note)


#: the untangling setups of MFEM TMOP: (2D metric, 3D metric, shifted barrier)
TMOP_UNTANGLE = {"untangling metric": (22, 313, False), "shifted barrier": (4, 360, True)}


def run_tmop_untangle(points, cells, setup: str, max_iter: int = 200) -> Run:
    """MFEM TMOP untangling (PyMFEM's mfem.ser), boundary fixed, P1 nodes, target
    IDEAL_SHAPE_UNIT_SIZE, Newton + MINRES, as MFEM's mesh-optimizer miniapp untangles.

    ``setup`` is a key of :data:`TMOP_UNTANGLE`. "untangling metric": mu 22
    (0.5 (|T|^2 - 2 tau) / (tau - tau0)) in 2D, mu 313 ((|T|^2 / 3) (tau - tau0)^(-2/3))
    in 3D (with finite-difference derivatives, as the miniapp's 3D example: mu 313's
    EvalP is not implemented), tau0 the mesh's smallest det T less 0.01 of the smallest
    cell size (the
    miniapp's choice; 0 when no cell is inverted), shared with the solver through
    SetMinDetPtr, which lowers it to 1.5 times the smallest det T before every
    Newton step while cells are inverted. "shifted barrier": mu 4 (2D) / mu 360 (3D)
    inside TMOP_WorstCaseUntangleOptimizer_Metric with BarrierType.Shifted (the
    miniapp's ``-btype 1``, its constants 2, 1.5, 0.001, 0.001), the quantiles from
    ComputeUntangleMetricQuantiles. The mesh keeps the cells' numbering
    (fix_orientation off), so a folded cell has det T < 0.
    """
    import mfem.ser as mfem

    tmop = mfem.tmop
    d = points.shape[1]
    quad_order = 4 if d == 2 else 2
    mesh, _, fes, x = tmop_mesh(points, cells, fix_orientation=False)
    id2, id3, shifted = TMOP_UNTANGLE[setup]
    mid = id2 if d == 2 else id3
    geometry = fes.GetFE(0).GetGeomType()
    ideal = mfem.Geometries.GetGeomToPerfGeomJac(geometry).Det()
    det_t = signed_volumes(points, cells) * (2 if d == 2 else 6) / ideal
    sizes = [mesh.GetElementSize(i) for i in range(mesh.GetNE())]
    min_det = mfem.doublep()
    min_det.assign(float(det_t.min() - 0.01 * min(sizes)) if det_t.min() <= 0 else 0.0)
    keep = [min_det]  # objects the C++ side refers to must outlive the solve
    if shifted:
        inner = getattr(tmop, f"TMOP_Metric_{mid:03d}")()
        metric = tmop.TMOP_WorstCaseUntangleOptimizer_Metric(
            inner, 2, 1.5, 0.001, 0.001,
            tmop.TMOP_WorstCaseUntangleOptimizer_Metric.BarrierType_Shifted,
            tmop.TMOP_WorstCaseUntangleOptimizer_Metric.WorstCaseType__None)
        keep.append(inner)
    else:
        metric = getattr(tmop, f"TMOP_Metric_{mid:03d}")(min_det.cast())
    target_c = tmop.TargetConstructor(tmop.TargetConstructor.IDEAL_SHAPE_UNIT_SIZE)
    integrator = tmop.TMOP_Integrator(metric, target_c)
    rules = mfem.IntegrationRules(0, mfem.Quadrature1D.GaussLobatto)
    integrator.SetIntegrationRules(rules, quad_order)
    if shifted:
        integrator.ComputeUntangleMetricQuantiles(x, fes)
    if mid == 313:  # its second derivatives are not implemented (the miniapp's -fd)
        integrator.EnableFiniteDifferences(x)
    form, solver, linear = tmop_newton(fes, integrator, rules, geometry, quad_order,
                                       max_iter, min_det)
    start = time.perf_counter()
    solver.Mult(mfem.Vector(0), x.GetTrueVector())
    seconds = time.perf_counter() - start
    x.SetFromTrueVector()
    out = x.GetDataArray().reshape(d, -1).T.copy()
    state = "converged" if solver.GetConverged() else "not converged"
    note = (f"metric {mid}" + (" in the shifted-barrier wrapper" if shifted else "")
            + f"; Newton {solver.GetNumIterations()} it., {state}")
    del keep
    return Run(out, cells.copy(), seconds, note)


def versions() -> dict:
    """Versions of the tools that are installed (absent ones are left out)."""
    from importlib.metadata import PackageNotFoundError, version

    result = {"python": sys.version.split()[0]}
    for name in ("preshape", "gmsh", "mmgpy", "mfem", "numpy", "scipy", "meshio"):
        try:
            result[name] = version(name)
        except PackageNotFoundError:
            pass
    try:
        import mmgpy

        result["mmg"] = mmgpy.MMG_VERSION
    except ImportError:
        pass
    return result


def temporary_directory() -> Path:
    """A fresh directory for one run's files."""
    return Path(tempfile.mkdtemp(prefix="preshape-compare-"))
