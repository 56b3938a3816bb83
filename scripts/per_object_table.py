"""Prints a per-object Markdown table from `dprost eval` reports: ADD(-S)@0.1d, ADD-S@0.1d and the mean and
median RE (symmetry-aware for symmetric objects, whose ids carry a *) of each run, then each run's pooled
ADD(-S)@0.1d and mean RE over all targets. A target without an estimate counts as a 180° RE.

Usage: python3 scripts/per_object_table.py [LABEL=]EVAL_DIR...   (LABEL defaults to the folder's name)
"""

import json
import os
import statistics
import sys


def load(arg):
    label, _, folder = arg.partition("=") if "=" in arg else ("", "", arg)
    with open(os.path.join(folder, "report.json")) as f:
        return label or os.path.basename(os.path.normpath(folder)), json.load(f)


def rotation_errors(report, obj=None):
    return [i["re_te"][0] if i["re_te"] else 180.0 for i in report["instances"]
            if obj is None or str(i["obj_id"]) == obj]


def main(args):
    runs = [load(a) for a in args]
    print("| object | run | ADD(-S)@0.1d | ADD-S@0.1d | mean RE (°) | median RE (°) |")
    print("|---|---|--:|--:|--:|--:|")
    for obj in sorted(runs[0][1]["objects"], key=int):
        for label, rep in runs:
            o = rep["objects"][obj]
            re = rotation_errors(rep, obj)
            name = obj + ("*" if o["symmetric"] else "")
            print(f"| {name} | {label} | {o['add(-s)']['0.1']:.1f} | {o['add-s']['0.1']:.1f} | "
                  f"{statistics.mean(re):.1f} | {statistics.median(re):.1f} |")
    print()
    print("| run | pooled ADD(-S)@0.1d | mean RE (°) |")
    print("|---|--:|--:|")
    for label, rep in runs:
        print(f"| {label} | {rep['pooled']['add(-s)']['0.1']:.1f} | {statistics.mean(rotation_errors(rep)):.2f} |")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])
