"""Export torchvision's RAFT / RAFT-small to the ONNX optical-flow contract of gotrack_cv (flow="onnx").

Contract: inputs "image0", "image1" float32 (N, 3, H, W) RGB in [0, 1] (the wrapper maps them to
RAFT's [-1, 1]), H and W multiples of 8; output "flow" (N, 2, H, W) float32 pixels image0 -> image1.

No download: --weights is a torchvision RAFT state dict the user already has (e.g.
raft_small_C_T_V2-01064c6d.pth / raft_large_C_T_SKHT_V2-ff5fadd5.pth), --random exports random
weights (for tests).  Usage:
  python tools/export_raft.py --weights raft_small.pth --small --out models/raft_small.onnx
  python tools/export_raft.py --random --small --out /tmp/raft_random.onnx [--static] [--iters 12]
Needs torch + torchvision (+ onnx, onnxscript); only its RAFT (pure Python) is used, so a
torchvision whose compiled ops do not load beside this torch is worked around.
"""
import argparse
import sys
import types

import numpy as np
import torch


def import_raft():
    try:
        from torchvision.models.optical_flow import raft_large, raft_small
    except (ImportError, RuntimeError, OSError):  # torchvision::nms etc. missing: skip the meta registrations
        for k in [k for k in sys.modules if k.startswith("torchvision")]:
            del sys.modules[k]
        sys.modules["torchvision._meta_registrations"] = types.ModuleType("torchvision._meta_registrations")
        from torchvision.models.optical_flow import raft_large, raft_small
    return raft_small, raft_large


class FlowContract(torch.nn.Module):
    """RAFT behind the contract: [0, 1] RGB pair -> final flow prediction."""

    def __init__(self, raft, iters: int):
        super().__init__()
        self.raft, self.iters = raft, iters

    def forward(self, image0, image1):
        return self.raft(2 * image0 - 1, 2 * image1 - 1, num_flow_updates=self.iters)[-1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--weights", help="torchvision RAFT state dict (.pth) you supply")
    src.add_argument("--random", action="store_true", help="random weights (testing only)")
    ap.add_argument("--small", action="store_true", help="RAFT-small instead of RAFT-large")
    ap.add_argument("--out", required=True)
    ap.add_argument("--iters", type=int, default=12, help="flow updates baked into the graph")
    ap.add_argument("--height", type=int, default=224)
    ap.add_argument("--width", type=int, default=224)
    ap.add_argument("--static", action="store_true", help="fixed H x W (if the dynamic export fails)")
    args = ap.parse_args()
    if args.height % 8 or args.width % 8:
        ap.error("--height and --width must be multiples of 8")
    raft_small, raft_large = import_raft()
    raft = (raft_small if args.small else raft_large)(weights=None)
    if args.weights:
        sd = torch.load(args.weights, map_location="cpu")
        sd = sd.get("state_dict", sd.get("model", sd))
        raft.load_state_dict({k.removeprefix("module."): v for k, v in sd.items()})
    net = FlowContract(raft.eval(), args.iters).eval()
    x0, x1 = torch.rand(2, 1, 3, args.height, args.width)
    dyn = None
    if not args.static:
        h, w = torch.export.Dim("h", min=4, max=256), torch.export.Dim("w", min=4, max=256)
        dyn = {k: {2: 8 * h, 3: 8 * w} for k in ("image0", "image1")}
    prog = torch.onnx.export(net, (x0, x1), dynamo=True, opset_version=18, input_names=["image0", "image1"],
                             output_names=["flow"], dynamic_shapes=dyn)
    prog.save(args.out, external_data=False)
    import onnxruntime as ort
    sess = ort.InferenceSession(args.out, providers=["CPUExecutionProvider"])
    with torch.no_grad():
        ref = net(x0, x1).numpy()
    got = sess.run(["flow"], {"image0": x0.numpy(), "image1": x1.numpy()})[0]
    print(f"wrote {args.out}: flow {got.shape}, max |onnx - torch| = {float(np.abs(got - ref).max()):.2e} px")


if __name__ == "__main__":
    main()
