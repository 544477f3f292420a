"""Train the GoTrack decoder (issue 20) on CPU and export it to models/gotrack_decoder.onnx.

The frozen DINOv2 ViT-S/14 encoder (gotrack_cv.learned.dinov2) turns the template and the crop of
each training pair into patch tokens ONCE (cached); a small two-branch cross-attention decoder
and a light upsampling head (tools/gotrack_net.py) learn per-template-pixel flow,
visibility and certainty on those tokens.  Stages (each resumable, all under --work):

    meshes   pip download --no-deps pybullet==3.2.7 robosuite==1.5.2, extract their object meshes
    pairs    render training pairs (gotrack_cv.data.pairs; not LM-O meshes), shards of 50
    tokens   DINOv2 tokens of every pair's template and crop (the encoder runs once per image)
    train    the decoder (seeded; resumes its own checkpoint work/ckpt.pt, or starts from --init, e.g. the
             shipped models/gotrack_decoder.onnx, whose initializers carry every parameter)
    export   ONNX + loss-curve picture (docs/gotrack_training.png)
    eval     the validation metrics of an exported decoder (--init) on this work folder's validation shards

    pip install -e .[train]
    nice -n 5 python tools/train_gotrack.py all --pairs 1550 --objects 64 --steps 1200  # the shipped model (its card)

Everything is deterministic given --seed (pair i is drawn from (seed, i); the last two token shards
are the validation set; the batch of step k from (seed, k), so a resumed run draws the same batches
as an uninterrupted one); torch runs with torch.manual_seed(seed) on one thread.
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
WORK = Path(os.environ.get("GOTRACK_TRAIN_DIR", Path.home() / ".cache" / "gotrack_cv" / "train"))
WHEELS = {"pybullet==3.2.7": ("pybullet_data/", ("random_urdfs/", "duck", "teddy", "lego/lego.obj", "jenga/",
                                                   "domino/", "soccerball", "objects/mug.obj", "torus/", "tray/")),
          "robosuite==1.5.2": ("robosuite/models/assets/objects/meshes/", ("",))}
SHARD = 50
NET_SIZE = 168        # network input (px): 12 x 12 DINOv2 patches; pairs are rendered at 224 and resized
BLOCK = 8             # DINOv2 block whose tokens the decoder reads
VAL_SHARDS = 2        # the last shards are held out for validation


def stage_meshes(work: Path) -> list[Path]:
    """Object meshes of the pybullet (zlib licence) and robosuite (MIT) wheels, extracted once."""
    out = work / "meshes"
    roots = [out / "pybullet", out / "robosuite"]
    if all(r.is_dir() for r in roots):
        return roots
    dl = work / "wheels"
    dl.mkdir(parents=True, exist_ok=True)
    for spec, (prefix, keep) in WHEELS.items():
        name = spec.split("==")[0]
        if not glob.glob(str(dl / f"{name}-*.whl")):
            subprocess.run([sys.executable, "-m", "pip", "download", "--no-deps", "-d", str(dl), spec], check=True)
        whl = sorted(glob.glob(str(dl / f"{name}-*.whl")))[-1]
        dest = out / ("pybullet" if name == "pybullet" else "robosuite")
        with zipfile.ZipFile(whl) as z:
            for m in z.namelist():
                rel = m[len(prefix):]
                if (m.startswith(prefix) and any(rel.startswith(k) for k in keep)
                        and m.lower().endswith((".obj", ".mtl", ".png", ".jpg")) and "vhacd" not in m.lower()
                        and "_col" not in m.lower() and z.getinfo(m).file_size < 3_000_000):
                    target = dest / rel
                    target.parent.mkdir(parents=True, exist_ok=True)
                    target.write_bytes(z.read(m))
    return roots


def _recipe(work: Path, recipe: str) -> str:
    """The work folder's recipe (written by its first stage; another one is refused: mixed data)."""
    f = work / "recipe.txt"
    if f.exists() and f.read_text().strip() != recipe:
        raise SystemExit(f"{work}: made with --recipe {f.read_text().strip()}, not {recipe}; use another --work")
    work.mkdir(parents=True, exist_ok=True)
    f.write_text(recipe)
    return recipe


def stage_pairs(work: Path, n_pairs: int, n_objects: int, seed: int, deadline: float, recipe: str = "v1") -> int:
    """Render shards pairs_NNNN.npz of SHARD pairs each until ``n_pairs`` or the deadline
    (recipe ``photo``: the stronger appearance gap of ``photo_gap_params``)."""
    from tqdm import tqdm

    from gotrack_cv.data.pairs import PairGenerator, photo_gap_params, training_objects

    pdir = work / "pairs"
    pdir.mkdir(parents=True, exist_ok=True)
    todo = [j for j in range(n_pairs // SHARD) if not (pdir / f"pairs_{j:04d}.npz").exists()]
    if todo:
        (work / "pairs.running").touch()
        objs = training_objects(n_objects, seed=seed, mesh_roots=stage_meshes(work))
        (work / "objects.json").write_text(json.dumps([o.name for o in objs], indent=0))
        gen = PairGenerator(objs, photo_gap_params() if _recipe(work, recipe) == "photo" else None, seed=seed)
        for j in tqdm(todo, desc="pairs", unit="shard"):
            if time.time() > deadline:
                break
            ps = [gen.pair(j * SHARD + i) for i in range(SHARD)]
            arr = dict(template=np.stack([p.template for p in ps]), crop=np.stack([p.crop for p in ps]),
                       mask=np.stack([p.template_mask for p in ps]),
                       depth=np.stack([p.template_depth for p in ps]).astype(np.float32),
                       flow=np.stack([p.flow for p in ps]).astype(np.float16),
                       visible=np.stack([p.visible for p in ps]), K=np.stack([p.K for p in ps]),
                       pose0=np.stack([p.pose0 for p in ps]), pose_gt=np.stack([p.pose_gt for p in ps]),
                       rot=np.float32([p.rot_deg for p in ps]), object=np.array([p.object for p in ps]))
            tmp = pdir / f"tmp_{j:04d}.npz"
            np.savez(tmp, **arr)
            tmp.rename(pdir / f"pairs_{j:04d}.npz")
        (work / "pairs.running").unlink(missing_ok=True)
    return len(glob.glob(str(pdir / "pairs_*.npz"))) * SHARD


def _resize(imgs, nearest=False):
    import cv2

    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_AREA
    return np.stack([cv2.resize(im, (NET_SIZE, NET_SIZE), interpolation=interp) for im in imgs])


def stage_tokens(work: Path, deadline: float, wait_for_pairs: bool = False) -> int:
    """tokens_NNNN.npz per pair shard: float16 (n, 384, 12, 12) template / crop tokens of block
    BLOCK, and the correlation target of each template patch (its crop patch, -1 = not visible)."""
    from gotrack_cv.learned.dinov2 import Encoder

    enc = Encoder(block=BLOCK, threads=1)  # the set-up's graph cut after BLOCK where it made one (same tokens)
    tdir = work / "tokens"
    tdir.mkdir(parents=True, exist_ok=True)
    done = 0
    while time.time() < deadline:
        todo = [f for f in sorted((work / "pairs").glob("pairs_*.npz"))
                if not (tdir / f.name.replace("pairs_", "tokens_")).exists()]
        if not todo:
            if wait_for_pairs and (work / "pairs.running").exists():
                time.sleep(20)
                continue
            break
        for f in todo:
            if time.time() > deadline:
                break
            d = np.load(f)
            g = NET_SIZE // 14
            tok = [enc.encode(_resize(d[k]), batch=10).tokens for k in ("template", "crop")]
            tok = [t.reshape(len(t), g, g, -1).transpose(0, 3, 1, 2).astype(np.float16) for t in tok]
            s = 224 / NET_SIZE  # patch centres of the network grid in the 224 px pair
            c = np.clip(np.round(((np.arange(g) * 14 + 6.5) + 0.5) * s - 0.5).astype(int), 0, 223)
            fl = d["flow"][:, c[:, None], c[None, :]].astype(np.float32)  # (n, g, g, 2)
            uc = (np.stack(np.meshgrid(c, c), -1)[None] + fl + 0.5) / s - 0.5  # crop px at NET_SIZE
            cell = np.floor(uc / 14).astype(int)
            ok = d["visible"][:, c[:, None], c[None, :]] & (cell >= 0).all(-1) & (cell < g).all(-1)
            target = np.where(ok, cell[..., 1] * g + cell[..., 0], -1).reshape(len(fl), -1)
            tmp = tdir / ("tmp_" + f.name)
            np.savez(tmp, template=tok[0], crop=tok[1], target=target.astype(np.int16))
            tmp.rename(tdir / f.name.replace("pairs_", "tokens_"))
            done += 1
            print(f"tokens: {f.name} ({done} shards this run)", flush=True)
    return len(list(tdir.glob("tokens_*.npz"))) * SHARD


class Data:
    """Token shards + the pairs' ground truth in memory; ``batch`` draws training samples."""

    def __init__(self, work: Path, names: list[str], images: bool = False):
        import torch

        self.torch = torch
        tt, ct, tg, mk, fl, vi, ti, ci = [], [], [], [], [], [], [], []
        for n in names:
            t = np.load(work / "tokens" / f"tokens_{n}.npz")
            d = np.load(work / "pairs" / f"pairs_{n}.npz")
            tt.append(t["template"]), ct.append(t["crop"]), tg.append(t["target"])
            mk.append(d["mask"]), fl.append(d["flow"]), vi.append(d["visible"])
            if images:  # BGR uint8 at NET_SIZE, for the fine head
                ti.append(_resize(d["template"])), ci.append(_resize(d["crop"]))
        self.tt, self.ct, self.target = np.concatenate(tt), np.concatenate(ct), np.concatenate(tg).astype(np.int64)
        self.mask, self.flow, self.vis = np.concatenate(mk), np.concatenate(fl), np.concatenate(vi)
        self.mask_net = _resize(self.mask.astype(np.uint8), nearest=True).astype(np.float32)[:, None]
        self.ti, self.ci = (np.concatenate(ti), np.concatenate(ci)) if images else (None, None)

    def __len__(self):
        return len(self.tt)

    def batch(self, idx, rng, points: int = 384):
        """Tensors of pairs ``idx``: tokens, mask, correlation target, and ``points`` random mask
        pixels each with their GT flow / visibility, in NET_SIZE pixels."""
        torch, s = self.torch, NET_SIZE / 224
        xy, fl, vi = [], [], []
        for i in idx:
            ys, xs = np.nonzero(self.mask[i])
            k = rng.integers(0, len(ys), points)
            ys, xs = ys[k], xs[k]
            xy.append(np.stack([(xs + 0.5) * s - 0.5, (ys + 0.5) * s - 0.5], 1))
            fl.append(self.flow[i, ys, xs].astype(np.float32) * s)
            vi.append(self.vis[i, ys, xs])
        f = lambda a, dt=torch.float32: torch.as_tensor(np.asarray(a)).to(dt)  # noqa: E731
        from gotrack_cv.learned.dinov2 import Encoder

        norm = Encoder.normalise  # the fine head's images: ImageNet-normalised RGB, as at run time
        imgs = (None, None) if self.ti is None else (f(norm(self.ti[idx])), f(norm(self.ci[idx])))
        return (f(self.tt[idx]), f(self.ct[idx]), f(self.mask_net[idx]), f(self.target[idx], torch.int64),
                f(np.stack(xy)), f(np.stack(fl)), f(np.stack(vi)), *imgs)


def losses(net, batch, thresh_px: float = 4.0 * NET_SIZE / 224):
    """The paper's BCE(visibility) + visible * L1(flow), plus the correlation's cross-entropy
    (the crop patch of each visible template patch) and BCE(certainty) for |flow error| < 4 px
    (of the 224 px crop); with a fine head also L1 of its refined flow where the coarse one is
    within 10 px (the metrics are then the refined flow's).  Returns (total, dict of floats)."""
    import torch
    import torch.nn.functional as F

    tt, ct, mk, target, xy, fl, vi, ti, ci = batch
    fields, logits = net.net(tt, ct, mk)
    flow, vlog, clog = net.net.sampled(fields, xy)
    ce = F.cross_entropy(logits.flatten(0, 1), target.flatten(), ignore_index=-1)
    bce = F.binary_cross_entropy_with_logits(vlog, vi)
    nv = vi.sum().clamp_min(1.0)
    l1 = ((flow - fl).abs().sum(-1) * vi).sum() / nv / 14.0
    fine_l1 = torch.zeros(())
    if net.fine is not None:  # the fine head learns where the coarse match is near (within 10 px of 168)
        near = vi * ((flow - fl).norm(dim=-1) < 10.0).float().detach()
        flow = net.fine(ti, ci, xy, flow)
        fine_l1 = ((flow - fl).abs().sum(-1) * near).sum() / near.sum().clamp_min(1.0) / 2.0
    err = (flow - fl).norm(dim=-1).detach()
    good = (err < thresh_px).float().detach()
    cert = (F.binary_cross_entropy_with_logits(clog, good, reduction="none") * vi).sum() / nv
    total = ce + bce + l1 + fine_l1 + 0.5 * cert
    within = float(((err < thresh_px).float() * vi).sum() / nv)
    vacc = float(((vlog > 0).float() == vi).float().mean())
    return total, dict(loss=total.item(), ce=ce.item(), vis_bce=bce.item(), flow_l1=l1.item(), fine_l1=fine_l1.item(),
                       cert=cert.item(),
                       epe=float(((err * vi).sum() / nv) * 224 / NET_SIZE), within4=within, vis_acc=vacc)


def load_onnx_weights(model, path) -> int:
    """Copy the parameters of an exported decoder (ONNX initializers named like the torch
    parameters, ``net.*`` / ``fine.*``) into ``model`` (a GoTrackModel); returns how many were
    found.  A fine head the file lacks keeps its fresh weights (a v1 decoder starts a photo run);
    any other missing parameter raises."""
    import onnx
    import torch
    from onnx import numpy_helper

    init = {i.name: numpy_helper.to_array(i) for i in onnx.load(str(path)).graph.initializer}
    state = model.state_dict()
    found, missing = 0, []
    for name, v in state.items():
        a = init.get(name, init.get(name.split(".", 1)[1]) if name.startswith("net.") else None)
        if a is not None and tuple(a.shape) == tuple(v.shape):
            state[name] = torch.as_tensor(a.copy())
            found += 1
        else:
            missing.append(name)
    if [n for n in missing if not n.startswith("fine.")]:
        raise SystemExit(f"{path}: {len(missing)} of {len(state)} parameters not found ({missing[:5]} ...)")
    if missing:
        print(f"{path}: no fine head inside; the fine head starts fresh ({len(missing)} tensors)")
    model.load_state_dict(state)
    return found


def val_batches(val: "Data", seed: int, batch: int = 16) -> list:
    """The fixed validation batches (the same pixels for every model, given the seed)."""
    vrng = np.random.default_rng(seed + 1)
    return [val.batch(np.arange(i, min(i + batch, len(val))), vrng) for i in range(0, len(val), batch)]


def evaluate(net, vbatches) -> dict:
    """Mean validation metrics of ``net`` (see :func:`losses`) over ``vbatches``."""
    import torch

    net.eval()
    with torch.no_grad():
        vs = [losses(net, b)[1] for b in vbatches]
    return {key: float(np.mean([x[key] for x in vs])) for key in vs[0]}


def stage_eval(work: Path, decoder: Path, seed: int) -> dict:
    """Validation metrics of an exported decoder (its config from the ONNX metadata, else the
    first shipped one's) on the validation shards of ``work``."""
    import onnx

    from gotrack_net import GoTrackModel

    meta = {p.key: p.value for p in onnx.load(str(decoder)).metadata_props}
    config = json.loads(meta["config"]) if "config" in meta else dict(dim=96, blocks=1, heads=4, in_dim=384,
                                                                      grid=NET_SIZE // 14)
    net = GoTrackModel(**config)
    load_onnx_weights(net, decoder)
    names = sorted(f.name[7:11] for f in (work / "tokens").glob("tokens_*.npz"))
    v = evaluate(net, val_batches(Data(work, names[-VAL_SHARDS:], images=net.fine is not None), seed))
    print(json.dumps(dict(decoder=str(decoder), val_shards=names[-VAL_SHARDS:], **v), indent=1))
    return v


def stage_train(work: Path, steps: int, seed: int, deadline: float, init=None, batch: int = 16,
                lr: float = 1e-3, dim: int = 96, blocks: int = 1, fine: bool = False, val_every: int = 25) -> Path:
    """Train (or resume) the decoder (and the fine head with ``fine``); checkpoint every 25 steps
    to work/ckpt.pt, validation every ``val_every`` steps (a multiple of 25)."""
    import torch

    from gotrack_net import GoTrackModel

    torch.manual_seed(seed)
    torch.set_num_threads(1)  # the machine is shared: one thread, nice 19
    names = sorted(f.name[7:11] for f in (work / "tokens").glob("tokens_*.npz"))
    if len(names) <= VAL_SHARDS:
        raise SystemExit(f"{work / 'tokens'}: {len(names)} token shards; run the pairs and tokens stages first")
    train = Data(work, names[:-VAL_SHARDS], images=fine)
    val = Data(work, names[-VAL_SHARDS:], images=fine)
    net = GoTrackModel(dim=dim, blocks=blocks, grid=NET_SIZE // 14, fine={} if fine else None)
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=0.02)
    sched = lambda k: min(1.0, (k + 1) / 50) * 0.5 * (1 + np.cos(np.pi * min(k / steps, 1.0)))  # noqa: E731
    ckpt = work / "ckpt.pt"
    state = dict(step=0, history=[], val=[], train_pairs=len(train), seconds=0.0, names=names)
    if ckpt.exists():
        c = torch.load(ckpt, weights_only=False)
        net.load_state_dict(c["net"]), opt.load_state_dict(c["opt"])
        state = c["state"]
        print(f"resumed at step {state['step']}")
    elif init:
        print(f"initialised from {init}: {load_onnx_weights(net, init)} tensors")
    vbatches = val_batches(val, seed, batch)
    if state["step"] == 0 and not state["val"]:
        state["val"].append(dict(step=0, **evaluate(net, vbatches)))  # where training starts (random or --init)
    t_last = time.time()
    while state["step"] < steps and time.time() < deadline:
        k = state["step"]
        for g in opt.param_groups:
            g["lr"] = lr * sched(k)
        net.train()
        rng = np.random.default_rng([seed, k])  # step k's batch depends on (seed, k) only: resuming is exact
        loss, info = losses(net, train.batch(rng.choice(len(train), batch, replace=False), rng))
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        state["step"] += 1
        state["history"].append(dict(step=state["step"], **info))
        if state["step"] % 25 == 0 or state["step"] == steps:
            if state["step"] % val_every == 0 or state["step"] == steps:
                state["val"].append(dict(step=state["step"], **evaluate(net, vbatches)))
            v = state["val"][-1]
            now = time.time()
            state["seconds"] += now - t_last
            t_last = now
            torch.save(dict(net=net.state_dict(), opt=opt.state_dict(), state=state, config=net.config), ckpt)
            print(f"step {state['step']}/{steps} train loss {np.mean([h['loss'] for h in state['history'][-25:]]):.3f} "
                  f"val loss {v['loss']:.3f} epe {v['epe']:.1f} px within4 {v['within4']:.3f} "
                  f"vis_acc {v['vis_acc']:.3f} ({state['seconds'] / 60:.1f} min)", flush=True)
    return ckpt


def _curve_picture(state, path: Path) -> None:
    """Training / validation loss and validation share of flows within 4 px, drawn with cv2."""
    import cv2

    W, H, pad = 900, 420, 50
    img = np.full((H, W, 3), 255, np.uint8)
    hist, val = state["history"], state["val"]
    steps = max(state["step"], 1)
    panels = [("loss (train: grey, val: blue)", [h["loss"] for h in hist], [v["loss"] for v in val]),
              ("val: share of visible flows within 4 px (green), visibility accuracy (red)",
               [v["within4"] for v in val], [v["vis_acc"] for v in val])]
    for p, (title, a, b) in enumerate(panels):
        x0, x1 = pad + p * W // 2, (p + 1) * W // 2 - 10
        y0, y1 = pad, H - pad
        cv2.rectangle(img, (x0, y0), (x1, y1), (0, 0, 0), 1)
        cv2.putText(img, title, (x0, y0 - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.36, (0, 0, 0), 1, cv2.LINE_AA)
        vals = [x for x in a + b if np.isfinite(x)]
        lo, hi = (0.0, 1.0) if p else (0.0, max(vals) if vals else 1.0)
        for frac in (0.0, 0.5, 1.0):
            y = int(y1 - frac * (y1 - y0))
            cv2.putText(img, f"{lo + frac * (hi - lo):.2f}", (x0 - 45, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                        (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, f"step {steps}", (x1 - 70, y1 + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)
        series = [(a, [h["step"] for h in hist] if not p else [v["step"] for v in val], (150, 150, 150) if not p
                   else (0, 160, 0)), (b, [v["step"] for v in val], (200, 80, 0) if not p else (0, 0, 200))]
        for ys, xs, col in series:
            if not p and col == (150, 150, 150) and len(ys) > 10:  # smooth the noisy per-step train loss
                ys = np.convolve(ys, np.ones(10) / 10, mode="valid").tolist()
                xs = xs[9:]
            pts = [(int(x0 + (x / steps) * (x1 - x0)), int(y1 - (y - lo) / max(hi - lo, 1e-9) * (y1 - y0)))
                   for x, y in zip(xs, ys)]
            if len(pts) > 1:
                cv2.polylines(img, [np.int32(pts)], False, col, 2, cv2.LINE_AA)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img)


def stage_export(work: Path, out: Path, picture: Path) -> dict:
    """ONNX (fixed NET_SIZE grid, dynamic batch) of the checkpoint, checked against torch; the
    loss-curve picture; returns the card's numbers."""
    import hashlib

    import onnxruntime as ort
    import torch

    from gotrack_net import Exported, GoTrackModel

    c = torch.load(work / "ckpt.pt", weights_only=False)
    net = GoTrackModel(**c["config"])
    net.load_state_dict(c["net"])
    net.eval()
    g = NET_SIZE // 14
    torch.manual_seed(0)
    args = (torch.randn(2, 384, g, g), torch.randn(2, 384, g, g), (torch.rand(2, 1, NET_SIZE, NET_SIZE) > 0.5).float())
    names = ["template_tokens", "crop_tokens", "template_mask"]
    if net.fine is not None:  # the fine head reads both images
        args += (torch.randn(2, 3, NET_SIZE, NET_SIZE), torch.randn(2, 3, NET_SIZE, NET_SIZE))
        names += ["template_image", "crop_image"]
    outs = ["flow", "visibility_logits", "certainty_logits"]
    torch.onnx.export(Exported(net), args, str(out), input_names=names, output_names=outs, opset_version=17,
                      dynamic_axes={n: {0: "N"} for n in names + outs}, do_constant_folding=False, dynamo=False)
    import onnx

    model = onnx.load(str(out))
    for k, v in dict(dinov2_block=str(BLOCK), trained_steps=str(c["state"]["step"]), config=json.dumps(c["config"]),
                     source="tools/train_gotrack.py (gotrack_cv)").items():
        model.metadata_props.append(onnx.StringStringEntryProto(key=k, value=v))
    onnx.save(model, str(out))
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    got = sess.run(outs, {n: a.numpy() for n, a in zip(names, args)})
    with torch.no_grad():
        ref = Exported(net)(*args)
    diff = max(float(np.abs(a - b.numpy()).max()) for a, b in zip(got, ref))
    _curve_picture(c["state"], picture)
    st = c["state"]
    card = dict(file=str(out.name), bytes=out.stat().st_size, sha256=hashlib.sha256(out.read_bytes()).hexdigest(),
                max_abs_diff_vs_torch=diff, steps=st["step"], train_pairs=st["train_pairs"],
                minutes=round(st["seconds"] / 60, 1), config=c["config"], val=st["val"][-1] if st["val"] else None,
                torch=torch.__version__)
    (work / "card.json").write_text(json.dumps(card, indent=1))
    print(json.dumps(card, indent=1))
    return card


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("stage", choices=("meshes", "pairs", "tokens", "train", "export", "all", "eval"))
    ap.add_argument("--work", type=Path, default=WORK, help="cache folder (meshes, pairs, tokens, checkpoints)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--recipe", choices=("v1", "photo"), default="v1",
                    help="v1: the shipped decoder's (issue 20); photo: stronger photo gap + pixel-level fine head (issue 32)")
    ap.add_argument("--pairs", type=int, default=4000, help="training pairs to render (multiple of 50)")
    ap.add_argument("--objects", type=int, default=64, help="training meshes")
    ap.add_argument("--minutes", type=float, default=90.0, help="wall-clock budget of the stage(s)")
    ap.add_argument("--steps", type=int, default=1200, help="training steps (batches of --batch pairs)")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--val-every", type=int, default=25, help="validation every this many steps (multiple of 25)")
    ap.add_argument("--dim", type=int, default=96, help="decoder width")
    ap.add_argument("--blocks", type=int, default=1, help="decoder blocks per branch")
    ap.add_argument("--no-fine-head", action="store_true", help="recipe photo's data without its fine head (ablation)")
    ap.add_argument("--init", help="start from this exported decoder (e.g. models/gotrack_decoder.onnx)")
    ap.add_argument("--wait", action="store_true", help="tokens: wait for a pairs stage running beside it")
    ap.add_argument("--out", type=Path, default=ROOT / "models" / "gotrack_decoder.onnx")
    ap.add_argument("--picture", type=Path, default=ROOT / "docs" / "gotrack_training.png")
    args = ap.parse_args()
    if args.val_every < 25 or args.val_every % 25:
        raise SystemExit(f"--val-every must be a multiple of 25 (the checkpoint interval), got {args.val_every}")
    t0 = time.time()
    deadline = t0 + 60 * args.minutes
    if args.stage in ("meshes", "all"):
        print("meshes:", stage_meshes(args.work))
    if args.stage in ("pairs", "all"):
        print("pairs:", stage_pairs(args.work, args.pairs, args.objects, args.seed, deadline, args.recipe))
    if args.stage in ("tokens", "all"):
        print("tokens:", stage_tokens(args.work, deadline, args.wait))
    if args.stage in ("train", "all"):
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        stage_train(args.work, args.steps, args.seed, deadline, args.init, args.batch, dim=args.dim,
                    blocks=args.blocks, fine=_recipe(args.work, args.recipe) == "photo" and not args.no_fine_head,
                    val_every=args.val_every)
    if args.stage in ("export", "all"):
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        stage_export(args.work, args.out, args.picture)
    if args.stage == "eval":
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        stage_eval(args.work, Path(args.init or args.out), args.seed)


if __name__ == "__main__":
    main()
