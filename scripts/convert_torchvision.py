#!/usr/bin/env python3
"""Convert a torchvision ResNet checkpoint (.pth) to the safetensors file `dprost train --pretrained FILE` reads.

The output keeps torchvision's parameter names (conv1.weight, bn1.running_mean, layer1.0.conv1.weight,
layer2.0.downsample.0.weight, ..., fc.weight). dprost drops fc.* and *.num_batches_tracked itself and maps
conv1 to its 6-channel stem, so the file is the unmodified state_dict. dprost never downloads anything: fetch
the weights with torchvision on a machine that has it.

Usage:
    pip install torch torchvision safetensors
    # either from torchvision's model zoo (downloads once into the torch hub cache):
    python3 scripts/convert_torchvision.py --arch resnet34 --out resnet34_imagenet.safetensors
    # or from a .pth file you already have:
    python3 scripts/convert_torchvision.py --pth resnet34-b627a593.pth --out resnet34_imagenet.safetensors

Not run in CI.
"""
import argparse
import sys


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--pth", help="a torchvision ResNet state_dict saved with torch.save")
    src.add_argument("--arch", choices=["resnet18", "resnet34"], help="take torchvision's ImageNet weights")
    ap.add_argument("--out", required=True, help="the safetensors file to write")
    args = ap.parse_args()

    import torch
    from safetensors.torch import save_file

    if args.pth:
        state = torch.load(args.pth, map_location="cpu", weights_only=True)
        if "state_dict" in state:
            state = state["state_dict"]
    else:
        import torchvision

        weights = {"resnet18": "ResNet18_Weights", "resnet34": "ResNet34_Weights"}[args.arch]
        model = getattr(torchvision.models, args.arch)(weights=getattr(torchvision.models, weights).IMAGENET1K_V1)
        state = model.state_dict()

    state = {k.removeprefix("module."): v.detach().contiguous() for k, v in state.items()}
    if "conv1.weight" not in state or "layer4.0.conv1.weight" not in state:
        sys.exit("not a torchvision ResNet state_dict (conv1.weight / layer4.0.conv1.weight missing)")
    save_file(state, args.out, metadata={"source": args.pth or args.arch})
    print(f"wrote {len(state)} tensors to {args.out}")


if __name__ == "__main__":
    main()
