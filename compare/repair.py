"""The repair comparison of ``make compare`` (docs/COMPARE.md, "Repair"): on folded
and sliver meshes, ``preshape repair`` beside gmsh's optimizers, mmg's move-only mode
and MFEM TMOP's untangling, judged by compare/repair_judge.py.

Every row runs in a forked child process, so that a tool that crashes (or runs past
ROW_TIMEOUT) becomes a row that says so instead of ending the comparison.
"""

from __future__ import annotations

import math
import multiprocessing
import traceback
from pathlib import Path

import numpy as np

from . import tools
from .repair_cases import RepairCase
from .repair_judge import judge_repair

#: a row whose first run takes longer than this is not run a second time
ONE_RUN_SECONDS = 10.0
#: a row still running after this is stopped and reported as such
ROW_TIMEOUT = 600.0
#: classifySurfaces' angle for planar meshes (keeps a folded plane one surface)
ONE_SURFACE = 2 * math.pi


def settings(case: RepairCase, workdir: Path) -> list[tuple[str, str, object]]:
    """(tool, setting, zero-argument runner) for every row of a case."""
    p, c = case.points, case.cells
    rows = [("preshape", "repair, defaults", lambda: tools.run_preshape_repair(p, c, workdir))]
    if case.surface:  # on the input triangles, as gmsh's relocation on a discrete surface
        rows.append(("preshape", "repair --projection polygon",
                     lambda: tools.run_preshape_repair(p, c, workdir,
                                                       ("--projection", "polygon"))))
    if case.cells.shape[1] == 3:
        crease = np.pi / 4 if case.surface else ONE_SURFACE
        for method in ("Laplace2D", "Relocate2D"):
            for passes in (1, 20):
                rows.append(("gmsh", f"{method}, {passes} pass{'es' * (passes > 1)}",
                             lambda m=method, n=passes: tools.run_gmsh(p, c, m, n, crease)))
        rows.append(("gmsh", "UntangleMeshGeometry",
                     lambda: tools.run_gmsh(p, c, "UntangleMeshGeometry", 1, crease)))
    else:
        for passes in (1, 20):
            rows.append(("gmsh", f"Relocate3D, {passes} pass{'es' * (passes > 1)}",
                         lambda n=passes: tools.run_gmsh(p, c, "Relocate3D", n)))
        for method, label in (("Netgen", "Netgen"), ("", "default tet optimizer"),
                              ("UntangleMeshGeometry", "UntangleMeshGeometry")):
            rows.append(("gmsh", f"{label}, 1 pass, force",
                         lambda m=method: tools.run_gmsh(p, c, m, 1, force=True)))
    for passes in (1, 10):
        rows.append(("mmg", f"move only, {passes} pass{'es' * (passes > 1)}",
                     lambda n=passes: tools.run_mmg(p, c, "1", n)))
    if not case.surface:
        for setup, (id2, id3, _) in tools.TMOP_UNTANGLE.items():
            mid = id2 if case.cells.shape[1] == 3 else id3
            rows.append(("MFEM TMOP", f"{setup}, metric {mid}",
                         lambda s=setup: tools.run_tmop_untangle(p, c, s)))
    return rows


def _child(runner, connection) -> None:
    """Run ``runner`` and send ("ok", Run) or ("error", message) back."""
    try:
        connection.send(("ok", runner()))
    except BaseException as error:  # noqa: BLE001 - every failure is a row result
        message = " ".join(str(error).split()).split(" ... in function")[0]
        connection.send(("error", f"{type(error).__name__}: {message[:300]}"))
        traceback.print_exc()
    finally:
        connection.close()


def run_isolated(runner, timeout: float = ROW_TIMEOUT):
    """``runner()`` in a forked child: a Run, or a string saying how it failed
    (the tool's error, a crash with its signal, or the timeout)."""
    context = multiprocessing.get_context("fork")
    receive, send = context.Pipe(duplex=False)
    process = context.Process(target=_child, args=(runner, send))
    process.start()
    send.close()
    result = None
    if receive.poll(timeout):
        try:
            result = receive.recv()
        except EOFError:
            result = None
    process.join(5 if result is not None else 0.1)
    if process.is_alive():
        process.kill()
        process.join()
        if result is None:
            return f"stopped after {timeout:.0f} s"
    if result is None:
        return f"crashed (exit code {process.exitcode})"
    return result[1]  # the Run, or the error message


def measure(case: RepairCase, run) -> dict:
    """The judge's measures of one tool's result, or a row without measures when the
    tool failed or left no cells."""
    if isinstance(run, str):
        return {"failed": run}
    if not len(run.cells) or run.cells.max() >= len(run.points):  # the nodes changed
        return {"failed": f"not measured: {run.note} (not move-only)"}
    return judge_repair(case.points, case.cells, run.points, run.cells)


def run_case(case: RepairCase, workdir: Path) -> list[dict]:
    """Every row of one case: the judge's measures, the faster of two wall times."""
    rows = []
    for tool, setting, runner in settings(case, workdir):
        run = run_isolated(runner)
        runs = 1
        if not isinstance(run, str) and run.seconds <= ONE_RUN_SECONDS:
            again = run_isolated(runner)
            if not isinstance(again, str):
                runs = 2
                if again.seconds < run.seconds:
                    run = again
        still = (not isinstance(run, str) and run.points.shape == case.points.shape
                 and np.array_equal(run.points, case.points))
        row = {"case": case.name, "tool": tool, "setting": setting, "runs": runs,
               "seconds": None if isinstance(run, str) else run.seconds,
               "note": "" if isinstance(run, str) else "; ".join(
                   filter(None, [run.note, "no node moved" if still else ""]))}
        row.update(measure(case, run))
        rows.append(row)
        print(f"{case.name:26s} {tool:10s} {setting:38s} "
              f"{row.get('folded_before', '-')!s:>5} -> {row.get('folded_after', '-')!s:5} "
              f"{fmt_angle(row.get('angle_after')):>6}  {row.get('failed', row['note'])}",
              flush=True)
    return rows


def fmt_angle(value) -> str:
    """An angle in degrees with one decimal, '–' for NaN or missing."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return f"{value:.1f}"


def table(rows: list[dict]) -> str:
    """The Markdown table of one repair case."""
    head = ("| tool | setting | folded | smallest angle ° | boundary deviation | time s "
            "| note |\n|" + " --- |" * 7)
    lines = [head]
    for r in rows:
        if "failed" in r:
            lines.append(f"| {r['tool']} | {r['setting']} | – | – | – | – | {r['failed']} |")
            continue
        note = "; ".join(filter(None, [
            r["note"], "" if r["kept"] else "connectivity changed (not move-only)",
            "" if r["runs"] == 2 else "one run"]))
        lines.append(
            f"| {r['tool']} | {r['setting']} | {r['folded_before']} → {r['folded_after']} "
            f"| {fmt_angle(r['angle_before'])} → {fmt_angle(r['angle_after'])} "
            f"| {r['boundary_deviation']:.2g} | {r['seconds']:.2f} | {note} |")
    return "\n".join(lines)


def losses(results: list[dict]) -> list[str]:
    """Where another tool did better than preshape: no folded cell left where preshape
    left some, or fewer folds, or as few folds and a larger smallest angle with a
    boundary deviation no larger than preshape's (or below 1e-9), as sentences."""
    found = []
    for case in dict.fromkeys(r["case"] for r in results):
        rows = [r for r in results if r["case"] == case and "failed" not in r]
        pre = next((r for r in rows if r["tool"] == "preshape"
                    and r["setting"] == "repair, defaults"), None)
        if pre is None:
            continue
        for r in rows:
            if r["tool"] == "preshape" or not r["kept"]:
                continue
            boundary_ok = r["boundary_deviation"] <= max(pre["boundary_deviation"], 1e-9)
            better_folds = r["folded_after"] < pre["folded_after"]
            better_angle = (r["folded_after"] == pre["folded_after"] and boundary_ok
                            and r["angle_after"] > pre["angle_after"] + 0.05)
            if better_folds or better_angle:
                found.append(
                    f"{case}: {r['tool']} ({r['setting']}) {r['folded_after']} folded, "
                    f"smallest angle {fmt_angle(r['angle_after'])}°, against preshape's "
                    f"{pre['folded_after']} folded, {fmt_angle(pre['angle_after'])}° "
                    f"(boundary deviation {r['boundary_deviation']:.2g} against "
                    f"{pre['boundary_deviation']:.2g})")
    return found


def section(results: list[dict], cases: list[RepairCase]) -> str:
    """The "## Repair" section of docs/COMPARE.md (up to the next section)."""
    parts = [
        "## Repair",
        "",
        "Folded meshes and meshes with slivers: `python -m compare.run --only repair` "
        "(`make compare` runs it too). preshape's `repair` against the tools' "
        "move-only optimizers and untanglers, on the same input, judged by "
        "`compare/repair_judge.py` (numpy and scipy only):",
        "",
        "- **folded**: cells folded over a neighbour before → after, whatever their "
        "numbering (two cells that share a facet must lie on opposite sides of it; "
        "marked are the cells with more folded than unfolded shared facets, the rule of "
        "preshape's `folded_cells`, written again in the judge). On a standalone surface: "
        "triangles whose normal turned by 90° or more from their input normal.",
        "- **smallest angle**: smallest angle (triangles) or dihedral angle (tetrahedra) "
        "of the cells not counted as folded, before → after.",
        "- **boundary deviation**: largest distance of a boundary node from the input's "
        "boundary (segments, triangles), on a surface of any node from the input "
        "triangles (exact: every facet near enough is measured), over the input's "
        "bounding-box diagonal.",
        "- **time**: wall time, the faster of two runs (one when the first took over "
        f"{ONE_RUN_SECONDS:.0f} s); preshape's includes starting its CLI and reading and "
        "writing the files, the others' are the optimizer call alone. Every row runs in "
        "a child process: a tool's error, crash or timeout "
        f"({ROW_TIMEOUT:.0f} s) is the row's result.",
        "",
        "Settings:",
        "",
        "- **preshape**: `python -m preshape_cli repair IN OUT --json` with its defaults "
        "(boundary nodes slide along the boundary, corners and feature lines kept; on a "
        "surface the nodes are put back onto the smooth reconstruction through the input "
        "nodes, which leaves the flat input triangles where the surface is curved), and "
        "on the surfaces also with `--projection polygon` (nodes kept on the input "
        "triangles). The cases are written without cell tags, so cuubat's interface is "
        "not kept as one. The list of losses below is against the defaults row.",
        "- **gmsh** `optimize(method, niter=passes)` imported as in the sections above; "
        "planar meshes with classifySurfaces' angle 2π instead of π/4 (a folded "
        "triangle's normal is turned by 180°, so π/4 splits a folded square into about "
        "150 surfaces and createGeometry then stops with \"Wrong topology of boundary "
        "mesh for parametrization\"); surfaces with π/4 (patches split at creases). "
        "Tetrahedra with `force=True` for Netgen, the default tet optimizer and "
        "UntangleMeshGeometry (without it they skip a discrete volume and move "
        "nothing); the boundary nodes of the tetrahedra are a discrete surface's, which "
        "the volume optimizers do not move. UntangleMeshGeometry is gmsh's own untangler, "
        "added beside the optimizers the issue names.",
        "- **mmg** (mmgpy) move-only, `remesh(noinsert=1, noswap=1)`, uniform size map "
        "(the input's mean edge length); mmgs on the surfaces.",
        "- **MFEM TMOP** (PyMFEM), every boundary node fixed, target "
        "`IDEAL_SHAPE_UNIT_SIZE`, Newton + MINRES, at most 200 iterations, the cells' "
        "numbering kept (MFEM's fix_orientation off, so a folded cell has det J < 0). "
        "*Untangling metric*: μ22 = 0.5(|T|² − 2τ)/(τ − τ0) in 2D, μ313 = "
        "|T|²(τ − τ0)^(−2/3)/3 in 3D (with finite-difference derivatives, as the "
        "miniapp's 3D example `-fd`: μ313's first derivative is not implemented in this "
        "version), τ0 below the smallest det J, shared with the solver through "
        "`SetMinDetPtr` (a `doublep` from Python), as the mesh-optimizer miniapp's "
        "`-mid 22` / `-mid 313`. *Shifted barrier*: μ4 (2D) inside "
        "`TMOP_WorstCaseUntangleOptimizer_Metric` with `BarrierType.Shifted` (the "
        "miniapp's `-btype 1`); in 3D the row asks for μ360 and MFEM refuses it (this "
        "version takes only the 2D metrics 4, 14 and 66 there), so the 3D shifted "
        "barrier is not reachable. Not on the surfaces: on a surface mesh (triangles in "
        "3D) PyMFEM's TMOP energy is NaN.",
        "",
    ]
    lost = losses(results)
    parts += ["Where a tool did better than preshape (no fold left where preshape left "
              "some, or the same folds and a larger smallest angle with a boundary "
              "deviation no larger):", ""]
    parts += ([f"- {sentence}{';' if i < len(lost) - 1 else '.'}"
               for i, sentence in enumerate(lost)] if lost else ["- nowhere."])
    for case in cases:
        rows = [r for r in results if r["case"] == case.name]
        if not rows:
            continue
        parts += ["", f"### Repair: {case.name}", "",
                  f"{case.source}: {len(case.points)} nodes, {len(case.cells)} "
                  f"{case.kind}.", "", table(rows)]
    return "\n".join(parts) + "\n"
