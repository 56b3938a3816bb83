"""Prints the Markdown tables of the recipe levers (docs/whole-sphere.md) for runs made by scripts/levers.sh: the
validation RE of stage 2 (symmetry-aware) at each validation, with the training samples seen by then, and
the `last` checkpoint on the test split (RUN-eval-last/stages.json): stage-1 and stage-2 ADD(-S)@0.1d and mean
RE, stage 2's mean TE, and the training time.

Usage: python3 scripts/lever_table.py [LABEL=]RUN_DIR...   (LABEL defaults to the folder's name)
"""

import json
import os
import sys


def load(arg):
    label, _, run = arg.partition("=") if "=" in arg else ("", "", arg)
    run = os.path.normpath(run)
    validations = []
    with open(os.path.join(run, "config.json")) as f:
        data = json.load(f)["data"]
        batch = data["n_real"] + data["n_pbr"]
    with open(os.path.join(run, "metrics.jsonl")) as f:
        for line in f:
            rec = json.loads(line)
            if rec["kind"] == "validation":
                validations.append((rec["step"] * batch, rec["stages"][-1]["re_deg"]))
    with open(f"{run}-eval-last/stages.json") as f:
        stages = json.load(f)["stages"]
    with open(os.path.join(run, "summary.json")) as f:
        summary = json.load(f)
    return label or os.path.basename(run), validations, stages, summary


def print_validations(runs, count):
    print("| lever | " + " | ".join(f"validation {k + 1}: samples, val RE s2 (°)" for k in range(count)) + " |")
    print("|---|" + "--:|" * count)
    for label, v, _, _ in runs:
        cells = [f"{n:,}: {re:.1f}" for n, re in v] + [""] * (count - len(v))
        print(f"| {label} | " + " | ".join(cells) + " |")
    print()


def main(args):
    runs = [load(a) for a in args]
    count = max(len(v) for _, v, _, _ in runs)
    if count:
        print_validations(runs, count)
    print("| lever | s1 ADD(-S)@0.1d | s2 ADD(-S)@0.1d | s1 mean RE (°) | s2 mean RE (°) | s2 mean TE (mm) "
          "| training (s) |")
    print("|---|--:|--:|--:|--:|--:|--:|")
    for label, _, stages, summary in runs:
        s1, s2 = stages[1], stages[-1]
        seconds = summary["wall_s"]
        print(f"| {label} | {s1['mean']['add(-s)']['0.1']:.1f} | {s2['mean']['add(-s)']['0.1']:.1f} | "
              f"{s1['mean_re_deg']:.2f} | {s2['mean_re_deg']:.2f} | {s2['mean_te_mm']:.1f} | {seconds:.0f} |")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])
