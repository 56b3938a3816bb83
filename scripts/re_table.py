"""Prints the rotation error of a dprost run from its metrics.jsonl, one row per validation: the training RE
of each stage (the mean over the logged steps since the previous row, BatchNorm in train mode) and the
validation RE of the initial pose and of each stage (eval mode, held-out views), with the validation
ADD(-S)@0.1d of the last stage. Without validations, one row per epoch.

Usage: python3 scripts/re_table.py RUN_DIR
"""

import json
import sys
from collections import defaultdict


def main(run_dir):
    train = defaultdict(list)
    validation = {}
    with open(f"{run_dir}/metrics.jsonl") as f:
        for line in f:
            rec = json.loads(line)
            if rec["kind"] == "train":
                train[rec["epoch"]].append([s.get("re_deg", float("nan")) for s in rec["stages"]])
            else:
                validation[rec["epoch"]] = rec
    stages = max((len(rows[0]) for rows in train.values()), default=0)
    head = ["epoch"] + [f"train RE s{i + 1}" for i in range(stages)]
    head += ["val RE init"] + [f"val RE s{i + 1}" for i in range(stages)] + ["val ADD s-last"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---:|" * len(head))
    ends = sorted(validation) or sorted(train)
    for k, epoch in enumerate(ends):
        first = ends[k - 1] + 1 if k else 0
        rows = [r for e in range(first, epoch + 1) for r in train.get(e, [])]
        cells = [str(epoch + 1)]
        for i in range(stages):
            vals = [r[i] for r in rows if i < len(r)]
            cells.append(f"{sum(vals) / len(vals):.1f}" if vals else "")
        v = validation.get(epoch)
        if v:
            cells.append(f"{v['initial']['re_deg']:.1f}")
            cells += [f"{s['re_deg']:.1f}" for s in v["stages"]]
            cells.append(f"{v['stages'][-1]['add_01d']:.3f}")
        else:
            cells += [""] * (stages + 2)
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
