"""Checkpoints as the DProST authors' Trainer writes them, for `dprost import --official` tests.

    python scripts/official_checkpoint.py --authors DProST --pytorch3d pytorch3d --out DIR [--pickles DIR]

builds their DProST model (random initial weights, ResNet34, 2 stages) and saves it with their
`BaseTrainer._save_checkpoint` (their ConfigParser config, an Adam optimizer state, `model_best.pth`) into
DIR/plain/, and, with the model wrapped once more as DDP would wrap it, with the `module.` prefix into
DIR/module/; the bad inputs beside them: a ResNet50 model (`res50/`), one without the rotation head
(`no_head/`) and a file that is not a checkpoint (`not_a_checkpoint.pth`); and one trained with `use_mesh`
(their YCB-V setting, `mesh/`). With --pickles, each
checkpoint's `data.pkl` is also copied there (tests rebuild the zip around it with seeded data).
"""

import argparse
import copy
import os
import shutil
import sys
import tempfile
import zipfile
from pathlib import Path
from types import SimpleNamespace

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import official_env  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--authors", required=True)
    ap.add_argument("--pytorch3d", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--pickles")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    official_env.setup(args.authors, args.pytorch3d)
    import logging

    import torch
    from base.base_trainer import BaseTrainer
    from model.model import DProST
    from parse_config import ConfigParser
    from utils.util import read_json

    torch.manual_seed(args.seed)
    work = Path(tempfile.mkdtemp(prefix="dprost-trainer-"))
    config = read_json(Path(args.authors) / "config.json")
    config["trainer"]["save_dir"] = str(work / "saved")
    cwd = os.getcwd()
    os.chdir(args.authors)  # their logger reads logger/logger_config.json
    parser = ConfigParser(config, run_id="import-test")
    os.chdir(cwd)

    class Wrapped(torch.nn.Module):
        def __init__(self, inner):
            super().__init__()
            self.module = inner

    def mesh_parser():
        mesh_config = copy.deepcopy(config)
        mesh_config["mesh_loader"]["args"]["use_mesh"] = True
        os.chdir(args.authors)
        mesh = ConfigParser(mesh_config, run_id="import-test-mesh")
        os.chdir(cwd)
        return mesh

    def save(name, model_name="res34", wrap=False, drop=None, config_parser=parser):
        model = DProST(img_ratio=0.5, bbox_size=128, iteration=2, model_name=model_name, N_z=64)
        if drop:
            delattr(model.local_network["2"], drop)
        module = Wrapped(model) if wrap else model
        trainer = SimpleNamespace(
            model=SimpleNamespace(module=module),
            optimizer=torch.optim.Adam(module.parameters(), lr=1e-4),
            mnt_best=torch.tensor(0.5),
            config=config_parser,
            checkpoint_dir=Path(args.out) / name,
            logger=logging.getLogger("trainer"),
        )
        trainer.checkpoint_dir.mkdir(parents=True, exist_ok=True)
        BaseTrainer._save_checkpoint(trainer, 100, save_best=True)
        path = trainer.checkpoint_dir / "model_best.pth"
        if args.pickles:
            os.makedirs(args.pickles, exist_ok=True)
            with zipfile.ZipFile(path) as z:
                pkl = next(n for n in z.namelist() if n.endswith("data.pkl"))
                with open(os.path.join(args.pickles, f"{name}.pkl"), "wb") as f:
                    f.write(z.read(pkl))
        print("wrote", path)

    save("plain")
    save("module", wrap=True)
    save("res50", model_name="res50")
    save("no_head", drop="rotat_fc")
    save("mesh", config_parser=mesh_parser())
    with open(os.path.join(args.out, "not_a_checkpoint.pth"), "w") as f:
        f.write("model weights are on Google Drive\n")
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
