"""``make compare``: every tool and setting on every case, one judge, docs/COMPARE.md.

    python -m compare.run [--only CASE-SUBSTRING | --only repair] [--out DIR] [--no-docs]

writes DIR/results.json (default out/compare) and docs/COMPARE.md (the README links it
with a three-line summary that holds no numbers). ``--only repair`` runs just the
repair comparison (compare/repair.py) and replaces only the "Repair" section of
docs/COMPARE.md, from DIR/repair.json.
Each row runs twice and keeps the faster wall time (once if the first run took
longer than ONE_RUN_SECONDS).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

import numpy as np

from . import repair, tools
from .cases import ROOT, Case, all_cases
from .judge import judge
from .repair_cases import RepairCase, all_repair_cases

PAPER = ["--boundary", "fixed", "--shape-weight", "0"]
#: a row whose first run takes longer than this is not run a second time (time budget)
ONE_RUN_SECONDS = 10.0


def settings(case: Case, workdir: Path) -> list[tuple[str, str, object]]:
    """(tool, setting, zero-argument runner) for every row of a case."""
    p, c, t = case.points, case.cells, case.target
    rows = [
        ("preshape", "defaults", lambda: tools.run_preshape(p, c, t, [], workdir)),
        ("preshape", "paper: " + " ".join(PAPER),
         lambda: tools.run_preshape(p, c, t, PAPER, workdir)),
    ]
    methods = ["Laplace2D", "Relocate2D"] if case.dim == 2 else ["Relocate3D"]
    for method in methods:
        for passes in (1, 20):
            rows.append(("gmsh", f"{method}, {passes} pass{'es' * (passes > 1)}",
                         lambda m=method, n=passes: tools.run_gmsh(p, c, m, n)))
    if case.dim == 3:
        rows.append(("gmsh", "default tet optimizer, 1 pass",
                     lambda: tools.run_gmsh(p, c, "", 1)))
    for passes in (1, 10):
        rows.append(("mmg", f"move only, {passes} pass{'es' * (passes > 1)}",
                     lambda n=passes: tools.run_mmg(p, c, t, n)))
    for metric, gamma in ((2, None), (7, None), (80, 0.5), (94, None)):
        mid = metric if case.dim == 2 else tools.TMOP_3D[metric]
        label = ("shape only" if metric == 2 else "size target") + f", metric {mid}"
        if gamma is not None:
            label += f", γ = {gamma}"
        rows.append(("MFEM TMOP", label,
                     lambda m=metric, g=gamma: tools.run_tmop(p, c, t, m, g)))
    return rows


def run_case(case: Case, workdir: Path) -> list[dict]:
    """Every row of one case: the judge's measures, the faster of two wall times."""
    results = [{"case": case.name, "tool": "input", "setting": "no tool (the baseline)",
                "seconds": 0.0, "runs": 0, "note": "",
                **judge(case.points, case.cells, case.points, case.cells, case.target)}]
    for tool, setting, runner in settings(case, workdir):
        last = runner()
        seconds = last.seconds
        runs = 1
        if seconds <= ONE_RUN_SECONDS:
            last = runner()
            seconds, runs = min(seconds, last.seconds), 2
        moved = last.points.shape == case.points.shape and not np.array_equal(
            last.points, case.points)
        note = "; ".join(filter(None, [last.note, "" if runs == 2 else "one run",
                                       "" if moved else "no node moved"]))
        row = {"case": case.name, "tool": tool, "setting": setting, "seconds": seconds,
               "runs": runs, "note": note}
        row.update(judge(case.points, case.cells, last.points, last.cells, case.target))
        if tool == "mmg" and setting.endswith("1 pass") and case.target != "1":
            uniform = tools.run_mmg(case.points, case.cells, "1", 1)
            row["same_as_uniform_map"] = bool(np.array_equal(uniform.points, last.points))
        results.append(row)
        print(f"{case.name:22s} {tool:10s} {setting:40s} "
              f"J0/J {row.get('ratio', float('nan')):8.3g}  {seconds:6.2f} s  {row['note']}",
              flush=True)
    return results


def fmt(value, digits: int = 3) -> str:
    """A number for the table: 3 significant digits, '–' for NaN or missing."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if isinstance(value, (int, np.integer)):
        return str(value)
    return f"{value:.{digits}g}"


def table(rows: list[dict]) -> str:
    """The Markdown table of one case."""
    head = ("| tool | setting | J0/J | carried ratio p1–p99 | own size ratio p1–p99 "
            "| min angle ° | p1 angle ° | radius ratio min | inverted | boundary moved (h) "
            "| time s | note |\n|" + " --- |" * 12)
    lines = [head]
    for r in rows:
        if not r["connectivity"]:
            lines.append(f"| {r['tool']} | {r['setting']} | connectivity changed: left out "
                         "| | | | | | | | " f"{r['seconds']:.2f} | {r['note']} |")
            continue
        note = r["note"]
        if "same_as_uniform_map" in r:
            note = "; ".join(filter(None, [note, (
                "nodes bitwise identical with a uniform size map's" if r["same_as_uniform_map"]
                else "differs from a uniform size map's run")]))
        lines.append(
            f"| {r['tool']} | {r['setting']} | {fmt(r['ratio'])} "
            f"| {fmt(r['carried_p1'])}–{fmt(r['carried_p99'])} "
            f"| {fmt(r['own_p1'])}–{fmt(r['own_p99'])} "
            f"| {r['angle_min']:.1f} | {r['angle_p1']:.1f} | {fmt(r['radius_ratio_min'])} "
            f"| {r['inverted']} | {fmt(r['boundary_dist'], 2)} | {r['seconds']:.2f} | {note} |")
    return "\n".join(lines)


def find(results, case, tool, setting_start):
    """The row of ``case`` whose tool is ``tool`` and setting starts with setting_start."""
    for r in results:
        if r["case"] == case and r["tool"] == tool and r["setting"].startswith(setting_start):
            return r
    raise KeyError((case, tool, setting_start))


def summary_block(results: list[dict]) -> str:
    """The generated summary of docs/COMPARE.md (numbers of this run)."""
    case = "square, graded"
    pre = find(results, case, "preshape", "defaults")
    paper = find(results, case, "preshape", "paper")
    relocate = find(results, case, "gmsh", "Relocate2D, 20")
    mmg = find(results, case, "mmg", "move only, 10")
    tmop = find(results, case, "MFEM TMOP", "size target, metric 80")
    shape = find(results, case, "MFEM TMOP", "shape only")
    gmsh_best = max(r["ratio"] for r in results if r["case"] == case and r["tool"] == "gmsh"
                    and r["connectivity"])
    identical = all(r.get("same_as_uniform_map", True) for r in results if r["tool"] == "mmg")

    def row(r):
        return (f"J0/J {fmt(r['ratio'])}, carried density ratio {fmt(r['carried_p1'])}–"
                f"{fmt(r['carried_p99'])}, smallest angle {r['angle_min']:.1f}°, "
                f"{r['seconds']:.1f} s")

    return (
        "Measured by `make compare` (one judge for every tool; the table, the commands "
        "and the versions are in [docs/COMPARE.md](docs/COMPARE.md)). On the paper's "
        "graded square, where J0/J says how much closer to the target density a tool "
        "brought the mesh (1: not at all):\n\n"
        f"- preshape, defaults: {row(pre)};\n"
        f"- preshape, the paper's problem (`{' '.join(PAPER)}`): {row(paper)};\n"
        f"- MFEM TMOP with a size target (metric 80, γ = 0.5, boundary fixed): {row(tmop)}; "
        f"shape only (metric 2): {row(shape)};\n"
        f"- gmsh Relocate2D, 20 passes: {row(relocate)} (gmsh's best J0/J on this case: "
        f"{fmt(gmsh_best)}; its optimizers take no density target);\n"
        f"- mmg move-only (`noinsert`, `noswap`), 10 passes with the size map: {row(mmg)}"
        + ("; after one pass its nodes are bitwise identical with those of a run with "
           "a uniform size map, on every graded case: move-only mmg does not follow the "
           "size map" if identical else "") + ".\n\n"
        + others(results) +
        "gmsh and mmg aim at cell shape and are better on angles; preshape and TMOP are "
        "the ones that follow the density. Times are wall times on a shared 2-core "
        "machine (noisy); preshape's include starting its CLI and reading and writing "
        "the files.")


def connectivity_sentence(results: list[dict]) -> str:
    """Which rows changed the connectivity (and were left out), as a sentence."""
    changed = [f"{r['tool']} {r['setting']} on {r['case']}" for r in results
               if not r["connectivity"]]
    if not changed:
        return ("No tool changed the connectivity in these settings (the default gmsh tet "
                "optimizer included), so no row is left out.")
    return "Left out because the tool changed the connectivity: " + "; ".join(changed) + "."


def others(results: list[dict]) -> str:
    """J0/J of the main rows on the disk with a hole and the cube, as a paragraph."""
    parts = []
    for case, relocate, mid in (("disk with a hole", "Relocate2D, 20", 80),
                                ("cube", "Relocate3D, 20", 332)):
        values = [
            ("preshape (defaults)", find(results, case, "preshape", "defaults")),
            ("preshape (paper)", find(results, case, "preshape", "paper")),
            (f"TMOP (metric {mid})", find(results, case, "MFEM TMOP",
                                          f"size target, metric {mid}")),
            (f"gmsh {relocate.split(',')[0]} (20 passes)", find(results, case, "gmsh",
                                                                 relocate)),
            ("mmg (10 passes)", find(results, case, "mmg", "move only, 10")),
        ]
        parts.append(f"on the {case}: " + ", ".join(
            f"{name} {fmt(r.get('ratio'))} (smallest angle {r['angle_min']:.1f}°)"
            for name, r in values))
    return "J0/J " + "; ".join(parts) + ".\n\n"


def compare_md(results: list[dict], cases: list[Case], info: dict, total: float,
               repair_rows: list[dict] | None = None,
               repair_cases: list[RepairCase] | None = None) -> str:
    """The whole of docs/COMPARE.md (the Repair section when repair_rows are given)."""
    parts = [
        "# How preshape compares: measured side by side",
        "",
        "Generated by `make compare` (`python -m compare.run`); do not edit by hand. "
        f"This run took {total:.0f} s on {info['machine']}, a machine shared with other "
        "work at the time, so the wall times are noisy.",
        "",
        "## Summary",
        "",
        summary_block(results).replace(
            "; the table, the commands and the versions are in [docs/COMPARE.md]"
            "(docs/COMPARE.md)", "; the tables are below"),
        "",
        connectivity_sentence(results),
        "",
        "## What is measured",
        "",
        "Every row is judged by `compare/judge.py`, which uses numpy, scipy and meshio "
        "only (nothing of preshape_cli), from the input mesh IN and the tool's output OUT:",
        "",
        "- **J0/J**: J of the paper's functional J = 1/2 Σ_C Σ_p w_p |C| (g(p) ρ_C − "
        "f(x_p))², g the input's P1 node density (mean of 1/|C0| over a node's cells, "
        "mass 1), ρ_C = |C0|/|C|, f = (∫g/∫q) q, degree-2 quadrature; J0 is J of IN "
        "itself. 1: no closer to the target; larger is better.",
        "- **carried ratio p1–p99**: g ρ_C / f at the cell centroids (what the functional "
        "measures: the input's density carried with the nodes, against the target).",
        "- **own size ratio p1–p99**: A*_C / |C| with A*_C = |Ω| q(x_C)^-1 / Σ q^-1 "
        "(target cell sizes that tile the domain; how TMOP sees it). A fresh, unoptimized "
        "mesh is not at 1 either.",
        "- **min angle**, **p1 angle**: smallest and 1st-percentile angle, dihedral angles "
        "in 3D; **radius ratio min**: d·r/R (1 for a regular simplex).",
        "- **inverted**: cells whose orientation differs from the input's; "
        "**boundary moved (h)**: largest distance of a boundary node from the input's "
        "boundary, in mean edge lengths of the input.",
        "- **connectivity**: a row whose tool changed the cells is left out (the judge "
        "needs the same cells).",
        "- **time**: wall time, the faster of two runs (one run when the first took "
        f"over {ONE_RUN_SECONDS:.0f} s, to keep `make compare` short); for "
        "gmsh, mmg and TMOP the optimizer call alone (in-process), for preshape the "
        "whole CLI command.",
        "",
        "## Tools and settings",
        "",
        "- **preshape**: `python -m preshape_cli optimize IN OUT --target T --json` with "
        f"its defaults, and with the paper's problem `{' '.join(PAPER)}`.",
        "- **gmsh** `gmsh.model.mesh.optimize(method, niter=passes)`. 2D: "
        "`classifySurfaces(pi/4, True, False, pi/6)` + `createGeometry()` first (without "
        "them the 2D optimizers were seen to move nothing on an imported mesh). 3D: "
        "classifySurfaces stops on a volume mesh (\"Wrong topology of boundary mesh "
        "for parametrization\"), "
        "so the boundary triangles form a discrete surface bounding the discrete volume. "
        "gmsh's optimizers take no density target.",
        "- **mmg** through mmgpy: `MmgMesh2D/3D(points, cells)`, "
        "`set_field(\"metric\", h)`, `remesh(noinsert=1, noswap=1)`, with the size map "
        "h ∝ q^(-1/d) scaled to the input's mean edge length, re-evaluated at the "
        "nodes before each pass.",
        "- **MFEM TMOP** through PyMFEM (`mfem.ser`): P1 nodes, every boundary node "
        "fixed, Newton (`TMOPNewtonSolver`) with MINRES, relative tolerance 1e-10, at "
        "most 200 iterations, Gauss–Lobatto rules of order 4 in 2D and 2 in 3D. Shape "
        "only: metric 2 (3D: 303) with `IDEAL_SHAPE_UNIT_SIZE`. Size target: metrics 7, "
        "80 (γ = 0.5), 94 "
        "(3D: 321, 332, 338; 94 and 338 take no γ in this version) with "
        "`DiscreteAdaptTC(IDEAL_SHAPE_GIVEN_SIZE)`, nodal target volumes c/q(x) "
        "normalised so that the targets at the centroids tile the domain, carried by "
        "`AdvectorCG` (the wheel has no GSLIB). γ = 0.5 for metric 80 is the value of "
        "0.3, 0.5, 0.7 and 0.9 that reached the highest J0/J on the graded square when "
        "this comparison was set up (larger γ weighs size more and costs angles; on the "
        "disk larger γ did better).",
        "",
        "## Versions",
        "",
        "| package | version |",
        "| --- | --- |",
        *[f"| {k} | {v} |" for k, v in info["versions"].items()],
        "",
        "## Results",
    ]
    for case in cases:
        rows = [r for r in results if r["case"] == case.name]
        parts += ["", f"### {case.name}", "",
                  f"{case.source}: {len(case.points)} nodes, {len(case.cells)} "
                  f"{'triangles' if case.dim == 2 else 'tetrahedra'}; target "
                  f"`{case.target}`.", "", table(rows)]
    if repair_rows:
        parts += ["", repair.section(repair_rows, repair_cases).rstrip("\n")]
    parts += ["", "## Commands", "", "```",
              "make compare                    # installs preshape[dev,compare], runs all "
              "of the above",
              "python -m compare.run --only cube           # one case, docs untouched",
              "python -m compare.run --only repair         # the Repair section only",
              "python -m compare.run --from out/compare/results.json   # docs from a run",
              "```", "",
              "Tools' outputs of the last run: `out/compare/case*/` (preshape's) and "
              "`out/compare/results.json` (every row's measures).", ""]
    return "\n".join(parts)


def replace_repair_section(text: str, new_section: str) -> str:
    """docs/COMPARE.md's text with its "## Repair" section (up to "## Commands")
    replaced by new_section, or inserted before "## Commands" when it has none."""
    end = text.index("\n## Commands")
    start = text.find("\n## Repair\n")
    start = end if start < 0 or start > end else start
    return text[:start] + "\n\n" + new_section.rstrip("\n") + "\n" + text[end:]


def run_repair(cases: list[RepairCase], out: Path) -> list[dict]:
    """Every row of the repair cases, each case's tool files in out/repairN."""
    rows = []
    for i, case in enumerate(cases):
        rows += repair.run_case(case, out / f"repair{i}")
    return rows


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", help="run the cases whose name contains this (then the "
                        "docs are not written)")
    parser.add_argument("--out", default=str(ROOT / "out" / "compare"))
    parser.add_argument("--no-docs", action="store_true",
                        help="do not write docs/COMPARE.md")
    parser.add_argument("--from", dest="results", metavar="JSON",
                        help="write the docs from the results.json of an earlier run "
                        "instead of running the tools")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    repair_cases = all_repair_cases()
    if args.only == "repair":
        start = time.perf_counter()
        rows = run_repair(repair_cases, out)
        (out / "repair.json").write_text(json.dumps(
            {"total": time.perf_counter() - start, "rows": rows}, indent=1))
        if not args.no_docs:
            page = ROOT / "docs" / "COMPARE.md"
            page.write_text(replace_repair_section(page.read_text(),
                                                   repair.section(rows, repair_cases)))
            print("wrote the Repair section of docs/COMPARE.md")
        print(f"total {time.perf_counter() - start:.0f} s")
        return
    cases = [c for c in all_cases() if not args.only or args.only in c.name]
    if args.results:
        saved = json.loads(Path(args.results).read_text())
        info, results, total = saved["info"], saved["rows"], saved["total"]
        repair_rows = saved.get("repair", [])
    else:
        start = time.perf_counter()
        results = []
        for i, case in enumerate(cases):
            results += run_case(case, out / f"case{i}")
        repair_rows = [] if args.only else run_repair(repair_cases, out)
        total = time.perf_counter() - start
        info = {"versions": tools.versions(), "machine":
                f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()}"}
        (out / "results.json").write_text(json.dumps(
            {"info": info, "total": total, "rows": results, "repair": repair_rows},
            indent=1))
    if not args.no_docs and not args.only:  # the docs need every case
        (ROOT / "docs" / "COMPARE.md").write_text(
            compare_md(results, cases, info, total, repair_rows, repair_cases))
        print("wrote docs/COMPARE.md")
    print(f"total {total:.0f} s")


if __name__ == "__main__":
    main()
