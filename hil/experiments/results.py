"""The results page (``docs/results.md``), generated from experiment outputs, never by hand.

    hil experiment cargo --out runs/cargo ... --results-page docs/results.md [--rendezvous-dir runs/rdv]
    hil experiment rendezvous --out runs/rdv ... --results-page docs/results.md --cargo-dir runs/cargo
    python -m hil.experiments.results --cargo runs/cargo --rendezvous runs/rdv --out docs/results.md

The page reads ``cargo.json`` / ``rendezvous.json`` and the CSV tables of the output
folders, copies their figures next to itself (``<page stem>/``), and lays our numbers
beside the paper's. Its account of the differences has two parts: comparisons computed
from the numbers (what matches, what does not, by how much), and the differences of
method that explain them, which are facts about this implementation and are stated
as such.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
from pathlib import Path

METHOD_DIFFERENCES = [
    ("Reward", "The paper's reward penalises the distance to the goal, the load displacement and a negative z, "
     "and rewards reaching equilibrium; its constants are not given. Ours is ρ = −‖p‖² − 5‖η‖² (DESIGN.md's "
     "measured recipe: c between 3 and 10 worked), with no goal bonus."),
    ("Discount and period", "γ = 0.99 and Δt = 0.02 s (50 Hz, the paper's planning rate). The paper's γ is not "
     "given; with γ <= 0.95 Convex Sum completed 0-30% in DESIGN.md's prototype."),
    ("Stopping rule", None),  # stopping_rule(settings): the numbers are the run's
    ("HOOT", "HOOT here is the deterministic hierarchical grid the paper describes (three levels, 11 values per "
     "axis, each level a tenth of the previous one's width around its best input), not the stochastic HOO tree "
     "search of the original HOOT. Its last level's spacing is a thousandth of the box (0.006 m/s² for the "
     "quadrotor's ±3 m/s²), so it can select the small inputs near the goal that the paper says its HOOT "
     "could not."),
    ("Start states", "3 m from the goal in a direction uniform on the sphere, at rest, load hanging; the paper "
     "does not say how its 100 start states were drawn."),
    ("Statistics", "Time to goal is averaged over the completed trials; final distance, final swing, maximum swing "
     "and compute time over all trials, failed ones included (their values at the 30 s horizon). The paper does "
     "not say which trials its columns average. A completed trajectory ends at its first state inside the success "
     "set, so its final distance sits just under 1 cm by construction, in the paper (0.83-0.98 cm) as here."),
    ("Compute time", "Summed decision time of one trajectory in Python/numpy on a shared 2-core machine, trials "
     "running in parallel; the paper's is Matlab on one core of an Intel Core i7. Only ratios between policies "
     "are comparable."),
    ("PyBullet plant", "The lockstep and realtime plants are a PyBullet multibody, not the model the policy plans "
     "with: the body (0.5 kg, the paper gives no mass) receives the force that would accelerate body and load "
     "together at u, so the body itself does not realise u (the load pulls on it); the tether is two passive "
     "revolute joints; physics at 1 kHz under a 50 Hz zero-order hold. The paper flew AscTec Hummingbirds "
     "instead and reports no Table III for them."),
    ("Rendezvous", "θ is learned with Convex Sum only and flown by all three policies (learning with discrete or "
     "HOOT would need 13^5 or 3·11^5 model evaluations per state per iteration). The reward adds a light speed "
     "penalty (0.01 (‖v_q‖² + ‖v_g‖²)); the ground robot's acceleration limit is 1.5 m/s², half the quadrotor's "
     "(the paper says only that it is lower)."),
]


def stopping_rule(settings: dict | None) -> str:
    """The learner's stopping rule with the run's numbers (``hil.learn.LearnSettings`` where the
    run's settings do not say)."""
    from hil.learn import LearnSettings

    s = settings or {}
    states = s.get("states", LearnSettings.states_per_iteration)
    window = s.get("window", LearnSettings.window)
    return (f"Each iteration samples {states:,} fresh states; learning stops when the mean of the last {window} θ "
            f"iterates has moved by at most {LearnSettings.tol:.0%} against the {window} before, and returns that mean. "
            "The paper's rule (‖θ_l − θ_(l−1)‖ <= ε) stopped 10-40% short of the fixed point with fresh samples every "
            "iteration, and the last iterate (or a short average) is too noisy: the velocity weight wanders for hundreds "
            "of iterations, and the axial policies stop holding the load when it drifts about a quarter towards zero "
            "(docs/cafvi-defaults.md measures the choice).")


def load(path: Path | None, name: str) -> dict | None:
    """``path/name`` as JSON (None for no ``path``); raises ValueError when the file is missing."""
    if path is None:
        return None
    f = Path(path) / name
    if not f.exists():
        raise ValueError(f"{f}: not found; expected the output folder of `hil experiment {name.split('.')[0]}`")
    return json.loads(f.read_text())


def write_page(path: str | Path, cargo_dir: str | Path | None = None, rendezvous_dir: str | Path | None = None,
               hardware_dir: str | Path | None = None) -> Path:
    """Write the results page to ``path`` from the given experiment folders; returns ``path``.
    ``hardware_dir``: an ``hil experiment hardware`` folder, whose Table IV comparison is included."""
    if cargo_dir is None and rendezvous_dir is None:
        raise ValueError("write_page: give cargo_dir and/or rendezvous_dir (experiment output folders)")
    path = Path(path)
    cargo = load(cargo_dir, "cargo.json")
    rdv = load(rendezvous_dir, "rendezvous.json")
    figs = path.parent / path.stem
    figs.mkdir(parents=True, exist_ok=True)
    lines = ["# Results: reproducing the CAFVI paper through the harness", "",
             "Generated by `hil.experiments.results` from the experiment outputs; do not edit by hand. "
             "Re-run the commands below to regenerate it.", ""]
    lines += summary_section(cargo, rdv)
    if cargo:
        lines += cargo_section(cargo, Path(cargo_dir), figs, path.parent)
    if rdv:
        lines += rendezvous_section(rdv, Path(rendezvous_dir), figs, path.parent)
    if hardware_dir is not None:
        lines += hardware_section(Path(hardware_dir))
    lines += ["## Differences of method", "",
              "These hold for every number above; the comparisons in each section say where they show.", ""]
    lines += [f"- **{k}.** {v if v is not None else stopping_rule((cargo or rdv or {}).get('settings'))}"
              for k, v in METHOD_DIFFERENCES]
    lines.append("")
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text("\n".join(lines))
    os.replace(tmp, path)
    return path


def hardware_section(folder: Path) -> list[str]:
    """CAFVI Table IV (the paper's hardware experiment) through the harness: ``hardware.md`` of an
    ``hil experiment hardware`` folder, under this page's heading level."""
    md = folder / "hardware.md"
    if not md.is_file():
        raise ValueError(f"--hardware {str(folder)!r}: no hardware.md (an `hil experiment hardware --out` folder)")
    body = md.read_text().splitlines()
    body = [("##" + ln[1:]) if ln.startswith("# ") else ("#" + ln if ln.startswith("## ") else ln) for ln in body]
    body[0] = "## Hardware experiment (CAFVI Table IV) through the harness"
    return body + ["", "What it shows and what it does not: [hardware.md](hardware.md).", ""]


def summary_section(cargo: dict | None, rdv: dict | None) -> list[str]:
    """The headline findings, computed from the outputs."""
    from hil.experiments.cafvi_paper import LABEL
    from hil.experiments.outputs import fmt

    lines = ["## Summary", ""]
    if cargo:
        by = {(r["plant"], r["policy"]): r for r in cargo["table3"]}
        cs = [f"{p} {fmt(by[(p, 'convex-sum')]['completed_pct'], '.0f')}%" for p in ("model", "lockstep", "realtime")
              if (p, "convex-sum") in by]
        if cs:
            m = by.get(("model", "convex-sum"))
            lines.append(f"- Cargo, Convex Sum completed: {', '.join(cs)} of {m['trials'] if m else '?'} trials (paper: 100% on "
                         f"its model); on the model {fmt(m['time_to_goal_s_mean']) if m else 'n/a'} s to the goal (paper 9.61 s), "
                         f"maximum swing {fmt(m['max_swing_deg_mean']) if m else 'n/a'}° (paper 9.52°).")
        others = [pol for (plant, pol) in by if plant == "model" and pol != "convex-sum"]
        if others:
            own = ", ".join(f"{LABEL[p]} {fmt(by[('model', p)]['completed_pct'], '.0f')}%" for p in others)
            lines.append(f"- Cargo, the other policies with their own θ (first learning seed) on the model: {own} "
                         "(paper: Discrete 70%, the rest 100%).")
        by_owner: dict[str, dict] = {}
        for r in cargo.get("table3_shared_theta") or []:
            by_owner.setdefault(r.get("theta_of", "convex-sum"), {})[r["policy"]] = r
        for owner, shared in by_owner.items():
            text = (f"- Cargo, every policy flying {LABEL[owner]}'s θ on the model: "
                    + ", ".join(f"{LABEL[p]} {fmt(r['completed_pct'], '.0f')}%" for p, r in shared.items()))
            mates = [p for p in shared if p != owner and ("model", p) in by]
            gains = [shared[p]["completed_pct"] - by[("model", p)]["completed_pct"] for p in mates]
            if gains and all(g >= 20 for g in gains):
                text += ("; every other policy completes far more often with this θ than with its own, so what "
                         "separates the policies in Table III here is mostly the θ each learned, not how it selects inputs")
            elif gains and all(g <= -20 for g in gains):
                text += "; every other policy completes far less often with this θ than with its own: this θ fails whoever flies it"
            elif all(r["completed_pct"] == 0 for r in shared.values()):
                flies = [LABEL[p] for p in mates if by[("model", p)]["completed_pct"] > 0]
                if flies:
                    text += (f"; no policy completes with this θ, {_and(flies)} included, which "
                             + ("completes with its own" if len(flies) == 1 else "complete with their own"))
                else:
                    text += "; no policy completes with this θ"
            lines.append(text + ".")
        spread = {}
        for l in cargo.get("learning", []):
            pct = l.get("completed_pct")
            if pct is not None and math.isfinite(pct):
                spread.setdefault(l["policy"], []).append(pct)
        wide = [f"{LABEL[p]} {min(v):.0f}-{max(v):.0f}%" for p, v in spread.items() if len(v) > 1 and max(v) - min(v) >= 5]
        if wide:
            lines.append(f"- Cargo, completion on the model across learning seeds: {', '.join(wide)}: one learning run per "
                         "policy, as in the paper, is not enough to rank the policies.")
        steady = [p for p, v in spread.items() if len(v) > 1 and min(v) >= 95.0]
        if steady:
            lines.append("- Cargo, every learning seed flies: " + ", ".join(
                f"{LABEL[p]} completed {_pct_range(spread[p])} on each of {len(spread[p])} seeds"
                for p in steady) + " (each seed's own θ on the model; the target was at least 95% on every seed).")
        missing = [LABEL[p] for p in cargo.get("paper", {}) if ("model", p) not in by]
        if missing:
            lines.append(f"- Cargo, not flown in this run: {_and(missing)} (Table III below has no row for them).")
        same = same_theta_groups(cargo.get("learning", []))
        for group in same:
            lines.append(f"- Cargo, {_and([LABEL[p] for p in group])} learned the same θ from the same samples "
                         f"(first learning seed, every component within {SAME_THETA_REL:.1%}): their Bellman backups agree, "
                         "so learning reached the same fixed point.")
    if rdv:
        parts = [f"{LABEL[r['policy']]} {'solved' if r['completed'] == r['trials'] == 1 else 'failed' if r['completed'] == 0 and r['trials'] == 1 else 'solved ' + str(r['completed']) + ' of ' + str(r['trials']) + ' start states'}"
                 + (f" in {fmt(r['time_to_goal_s_mean'])} s" + (" on average" if r["completed"] > 1 else "") if r["completed"] else "")
                 for r in rdv["table"] if r["plant"] == "model"]
        if parts:
            lines.append(f"- Rendezvous on the model: {', '.join(parts)} (paper: Convex Sum solves it in 8.54 s; HOOT and "
                         "discrete fail).")
    lines.append("")
    return lines if len(lines) > 3 else []


SAME_THETA_REL = 0.005  # θ components this close (relative) count as the same fixed point


def _pct_range(values: list[float]) -> str:
    lo, hi = min(values), max(values)
    return f"{lo:.0f}%" if round(lo) == round(hi) else f"{lo:.0f}-{hi:.0f}%"


def _and(names: list[str]) -> str:
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def _theta(row: dict) -> list:
    """θ of a learning-table row, from its ``theta_0``, ``theta_1``, ... columns."""
    return [row[f"theta_{i}"] for i in range(sum(k.startswith("theta_") for k in row))]


def same_theta_groups(learning: list[dict]) -> list[list[str]]:
    """Policies whose flown θ (first learning seed) agree component by component within
    :data:`SAME_THETA_REL`, as groups of two or more, in the order they first appear."""
    thetas = {}
    for row in learning:
        if row.get("flown_in_table3") and row["policy"] not in thetas:
            th = _theta(row)
            if th and all(isinstance(t, (int, float)) and math.isfinite(t) for t in th):
                thetas[row["policy"]] = th
    groups: list[list[str]] = []
    for pol, th in thetas.items():
        for g in groups:
            ref = thetas[g[0]]
            if all(abs(a - b) <= SAME_THETA_REL * max(abs(a), abs(b)) for a, b in zip(th, ref)):
                g.append(pol)
                break
        else:
            groups.append([pol])
    return [g for g in groups if len(g) > 1]


def _copy_figs(plots, src: Path, figs: Path, page_dir: Path, prefix: str) -> list[str]:
    out = []
    for p in plots:
        if (src / p).exists():
            dst = figs / f"{prefix}_{p}"
            shutil.copyfile(src / p, dst)
            out.append(f"![{prefix} {p[:-4]}]({os.path.relpath(dst, page_dir)})")
    return out


def _md(src: Path, name: str) -> str:
    f = src / name
    return f.read_text().strip() if f.exists() else f"({name} missing)"


def cargo_section(c: dict, src: Path, figs: Path, page_dir: Path) -> list[str]:
    """The cargo section: ``cargo.json`` (``c``) and the Markdown tables of its folder ``src``,
    the comparisons with the paper, and its figures copied into ``figs``."""
    from hil.experiments.cafvi_paper import LABEL
    from hil.experiments.outputs import fmt, wall_time_line
    from hil.experiments.trials import STAGES

    s = c["settings"]
    lines = ["## Cargo delivery (CAFVI Section IV-B, Table III, Fig. 5 and 6)", ""]
    if s.get("command"):
        lines += [f"Command: `{s['command']}`", ""]
    fresh = set((s.get("stage_times") or {}).keys())
    reused = set(STAGES) - fresh  # a flown stage with no whole-stage time read (part of) its trials
    lines += [wall_time_line(c["timings_s"], reused, head=f"Measured on {c['machine']}. Wall time of this run: ") + ".",
              "", "### Table III, ours beside the paper's (in brackets)", "", _md(src, "table3.md"), ""]
    if c.get("checks"):
        lines += ["### Targets", ""]
        for k in c["checks"]:
            mark = {True: "met", False: "**not met**", None: "not measured in this run"}[k["ok"]]
            lines.append(f"- {k['target']}: {k['measured']} ({mark})")
        lines.append("")
    if (src / "table3_shared_theta.md").exists():
        lines += ["### The action selectors with one θ (learning taken out)", "", _md(src, "table3_shared_theta.md"), ""]
    if (src / "harness.md").exists():
        lines += ["### What the harness did in the lockstep and realtime trials", "", _md(src, "harness.md"), ""]
    lines += ["### Learning (Fig. 5) and the spread across learning seeds", "", _md(src, "learning.md"), ""]
    lines += compare_cargo(c)
    if c.get("decision_ms"):
        lines += ["Time per decision on the model (ms: mean wall / mean CPU / worst wall): " + "; ".join(
            f"{LABEL[p]} {fmt(d['mean_ms'], '.3f')} / {fmt(d.get('cpu_mean_ms'), '.3f')} / {fmt(d['max_ms'], '.1f')}"
            for p, d in c["decision_ms"].items()) + ".", ""]
    lines += _copy_figs(c.get("plots", []), src, figs, page_dir, "cargo") + [""]
    return lines


def compare_cargo(c: dict) -> list[str]:
    """Where the numbers match the paper and where not, computed."""
    from hil.experiments.cafvi_paper import LABEL
    from hil.experiments.outputs import fmt
    from hil.experiments.statistics import compute_time_s

    paper = c["paper"]
    lines = ["### Where the cargo numbers match the paper and where they do not", ""]
    by_plant: dict[str, list[dict]] = {}
    for r in c["table3"]:
        by_plant.setdefault(r["plant"], []).append(r)
    model = {r["policy"]: r for r in by_plant.get("model", [])}
    for pol, r in model.items():
        pp = paper[pol]
        parts = []
        done = r["completed_pct"]
        parts.append(f"completed {fmt(done, '.0f')}% vs {pp['completed_pct']:.0f}%"
                     + (" (same)" if abs(done - pp["completed_pct"]) < 0.5 else
                        " (more)" if done > pp["completed_pct"] else " (**fewer**)"))
        t = r.get("time_to_goal_s_mean")
        if t is not None and math.isfinite(t):
            ratio = t / pp["t"][0]
            parts.append(f"time to goal {fmt(t)} s vs {pp['t'][0]} s ({ratio:.2f}x{', within one paper σ' if abs(t - pp['t'][0]) <= pp['t'][1] else ''})")
        for key, pk, label in (("final_distance_cm_mean", "p_cm", "final distance"), ("final_swing_deg_mean", "eta", "final swing"),
                               ("max_swing_deg_mean", "max_eta", "max swing")):
            v = r.get(key)
            if v is None or not math.isfinite(v):
                continue
            unit = "cm" if pk == "p_cm" else "°"
            verdict = "no worse" if v <= pp[pk][0] else f"**worse** by {v - pp[pk][0]:.3g}"
            parts.append(f"{label} {v:.3g} {unit} vs {pp[pk][0]} ({verdict})")
        comp = compute_time_s(r)
        if comp is not None and math.isfinite(comp):
            ratio = pp["compute"][0] / comp if comp > 0 else math.inf
            parts.append(f"compute {fmt(comp, '.3f')} s vs {pp['compute'][0]} s ("
                         + (f"{ratio:.1f}x faster" if ratio >= 1 else f"**{1 / ratio:.1f}x slower**") + ")")
        lines.append(f"- Model, {LABEL[pol]}: " + "; ".join(parts) + ".")
    if model:
        ranks = sorted(model.values(), key=lambda r: r["max_swing_deg_mean"])
        lines.append(f"- Ordering of maximum swing on the model: {' < '.join(LABEL[r['policy']] for r in ranks)} "
                     f"(paper: Convex Sum < Discrete < Manhattan < Axial Sum < HOOT).")
        comp = sorted(model.values(), key=compute_time_s)
        lines.append(f"- Ordering of compute time on the model: {' < '.join(LABEL[r['policy']] for r in comp)} "
                     f"(paper: Convex Sum < Axial Sum < Manhattan < HOOT < Discrete).")
    for plant in ("lockstep", "realtime"):
        rows = {r["policy"]: r for r in by_plant.get(plant, [])}
        for pol, r in rows.items():
            m = model.get(pol)
            gap = ""
            if m is not None:
                gap = (f" (model: {fmt(m['completed_pct'], '.0f')}%, max swing {fmt(m['max_swing_deg_mean'])}°, "
                       f"time to goal {fmt(m['time_to_goal_s_mean'])} s)")
            lines.append(f"- {plant.capitalize()} PyBullet plant, {LABEL[pol]}: completed {fmt(r['completed_pct'], '.0f')}%, "
                         f"max swing {fmt(r['max_swing_deg_mean'])}°, time to goal {fmt(r['time_to_goal_s_mean'])} s, "
                         f"final distance {fmt(r['final_distance_cm_mean'])} cm{gap}.")
    learning = c.get("learning", [])
    if learning:
        neg = [f"{LABEL[l['policy']]} seed {l['seed']}" for l in learning if not l["all_negative"]]
        lines.append("- θ all negative for every policy and seed, as the paper reports." if not neg else
                     f"- θ **not** all negative for: {', '.join(neg)} (the paper reports all negative).")
        spread = {}
        for l in learning:
            if l.get("completed_pct") is not None and math.isfinite(l["completed_pct"]):
                spread.setdefault(l["policy"], []).append((l["seed"], l["completed_pct"]))
        parts = []
        for pol, v in spread.items():
            pcts = [p for _, p in v]
            text = f"{LABEL[pol]} {min(pcts):.0f}-{max(pcts):.0f}% over {len(v)} seed(s)" if len(v) > 1 else \
                f"{LABEL[pol]} {pcts[0]:.0f}% (one seed)"
            worst = min(v, key=lambda sp: sp[1])
            if len(v) > 1 and max(pcts) - min(pcts) >= 5:
                text += f" (worst: seed {worst[0]})"
            parts.append(text)
        if parts:
            lines.append("- Completion on the model across learning seeds: " + "; ".join(parts)
                         + ". The paper reports one learning run per policy.")
    shapes = [x for x in c.get("failures", []) if x.get("last_10s_distance_m")]
    if shapes:
        lines.append("- Shape of the failed trials whose trajectories were kept (distance to the goal over their last 10 s): "
                     + "; ".join(f"{x['plant']} / {LABEL[x['policy']]} #{x['trial']}: {x['last_10s_distance_m'][0]:.3f}-"
                                 f"{x['last_10s_distance_m'][1]:.3f} m" for x in shapes[:12])
                     + ". A range that neither shrinks to 0 nor grows is a limit cycle around the goal.")
    thetas = {}
    for l in learning:
        th = _theta(l)
        if l.get("completed_pct") is not None and math.isfinite(l["completed_pct"]):
            thetas.setdefault(l["policy"], []).append((th, l["completed_pct"]))
    for pol, v in thetas.items():
        if len(v) > 1:
            lines.append(f"- {LABEL[pol]}, θ against completion on the model: "
                         + "; ".join("[" + ", ".join(f"{t:.3g}" for t in th) + f"] → {pct:.0f}%" for th, pct in sorted(v, key=lambda a: -a[1])))
    f = c.get("failures", [])
    if f:
        counts: dict[tuple, int] = {}
        for x in f:
            counts[(x["plant"], x["policy"])] = counts.get((x["plant"], x["policy"]), 0) + 1
        lines.append("- Trials that did not complete: " + ", ".join(f"{p} / {LABEL[q]}: {n}" for (p, q), n in counts.items())
                     + " (each is listed in the experiment's cargo.md and trials.csv).")
    lines.append("")
    return lines


def rendezvous_section(r: dict, src: Path, figs: Path, page_dir: Path) -> list[str]:
    """The rendezvous section: ``rendezvous.json`` (``r``), the table of its folder ``src``,
    per stage and policy whether it agrees with the paper, and its figures copied into ``figs``."""
    from hil.experiments.cafvi_paper import LABEL
    from hil.experiments.outputs import fmt

    s = r["settings"]
    lines = ["## Rendezvous (CAFVI Section IV-C, Fig. 9)", ""]
    if s.get("command"):
        lines += [f"Command: `{s['command']}`", ""]
    lines += [f"Measured on {r['machine']}. Wall time: " + ", ".join(f"{k[:-2]} {v:.0f} s" for k, v in r["timings_s"].items()) + ".",
              "", _md(src, "table.md"), ""]
    lines += ["### Where the rendezvous numbers match the paper and where they do not", ""]
    for row in r["table"]:
        pp = r["paper"][row["policy"]]
        solved = row["completed"] == row["trials"]
        none = row["completed"] == 0
        ours = ("solved " + ("every" if solved else f"{row['completed']} of {row['trials']}") + " trajectory" if not none
                else "solved none")
        agree = (pp["solved"] and solved) or (not pp["solved"] and none)
        extra = ""
        if not none:
            cpu = row.get("compute_cpu_s_mean")
            extra = (f", trajectory {fmt(row['time_to_goal_s_mean'])} s, compute {fmt(row['compute_s_mean'], '.3f')} s wall"
                     + (f" ({fmt(cpu, '.3f')} s CPU)" if cpu is not None and math.isfinite(cpu) else ""))
        ref = (f"solves it, {pp['trajectory_s']} s trajectory in {pp['compute_s']} s" if pp["solved"] else "fails")
        lines.append(f"- {row['plant']}, {LABEL[row['policy']]}: {ours}{extra}; paper: {ref} "
                     f"({'agrees' if agree else '**differs**'}).")
    lines.append("")
    for l in r.get("learning", []):
        lines.append(f"- Convex Sum θ, seed {l['seed']}: {l['verdict']}")
    lines.append("")
    lines += _copy_figs(r.get("plots", []), src, figs, page_dir, "rendezvous") + [""]
    return lines


def main(argv: list[str] | None = None) -> int:
    """``python -m hil.experiments.results``: 2 (the reason on stderr) for missing outputs, else 0."""
    parser = argparse.ArgumentParser(prog="python -m hil.experiments.results", description=__doc__.splitlines()[0])
    parser.add_argument("--cargo", type=Path, help="`hil experiment cargo` output folder")
    parser.add_argument("--rendezvous", type=Path, help="`hil experiment rendezvous` output folder")
    parser.add_argument("--hardware", type=Path, help="`hil experiment hardware` output folder (Table IV)")
    parser.add_argument("--out", type=Path, default=Path("docs/results.md"))
    args = parser.parse_args(argv)
    try:
        print(write_page(args.out, args.cargo, args.rendezvous, args.hardware))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
