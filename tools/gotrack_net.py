"""The GoTrack decoder in torch (training and ONNX export only; the toolkit runs the ONNX file).

Input: frozen DINOv2 ViT-S/14 patch tokens of the template and of the crop as (N, 384, h, w)
maps, and the template mask (N, 1, 14h, 14w).  A two-branch transformer decoder (CroCo-style:
each block = self-attention, cross-attention to the other branch, MLP; the paper uses 12 blocks
of 768-d, this one ``blocks`` of ``dim``) refines both token sets; a correlation of the refined
tokens gives each template patch its crop patch (soft-argmax in a 3x3 window around the best
match), and a light head adds a sub-patch residual, a local affine flow model (2x2 Jacobian),
visibility and certainty logits.  Upsampling to pixels: every pixel takes the bilinear blend of
its neighbouring patches' affine flow models (exact for a locally affine warp) and of their
logits.  Output: ``flow`` (N, 2, 14h, 14w) template -> crop px, ``visibility_logits`` and
``certainty_logits`` (N, 1, 14h, 14w).  Recipe ``photo`` (issue 32) adds :class:`FineHead`, which
reads both images (ImageNet-normalised RGB) and refines the flow below one patch.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

PATCH = 14


class Block(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.n1, self.n2, self.n3, self.nm = (nn.LayerNorm(dim) for _ in range(4))
        self.self_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.mlp = nn.Sequential(nn.Linear(dim, 3 * dim), nn.GELU(), nn.Linear(3 * dim, dim))

    def forward(self, x, other):
        h = self.n1(x)
        x = x + self.self_attn(h, h, h, need_weights=False)[0]
        o = self.nm(other)
        x = x + self.cross_attn(self.n2(x), o, o, need_weights=False)[0]
        return x + self.mlp(self.n3(x))


class GoTrackDecoder(nn.Module):
    """See the module docstring; ``grid`` = tokens per side of the training crops (positional
    embedding size; other grids are interpolated)."""

    def __init__(self, dim: int = 128, blocks: int = 3, heads: int = 4, in_dim: int = 384, grid: int = 16):
        super().__init__()
        self.config = dict(dim=dim, blocks=blocks, heads=heads, in_dim=in_dim, grid=grid)
        self.proj_t, self.proj_c = nn.Linear(in_dim, dim), nn.Linear(in_dim, dim)
        self.pos = nn.Parameter(torch.zeros(1, dim, grid, grid))
        nn.init.trunc_normal_(self.pos, std=0.02)
        self.mask_emb = nn.Parameter(torch.zeros(dim))
        self.branch_t = nn.ModuleList(Block(dim, heads) for _ in range(blocks))
        self.branch_c = nn.ModuleList(Block(dim, heads) for _ in range(blocks))
        self.norm_t, self.norm_c = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.key_t, self.key_c = nn.Linear(dim, dim), nn.Linear(dim, dim)
        self.log_scale = nn.Parameter(torch.tensor(3.0))
        # residual flow (2, in patches), Jacobian (4), visibility, certainty
        self.head = nn.Sequential(nn.Linear(dim + 3, dim), nn.GELU(), nn.Linear(dim, 8))
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)

    def correlation(self, t_tok, c_tok, t_mask):
        """Refined tokens -> (N, T, C) correlation logits (T template, C crop patches)."""
        N, _, h, w = t_tok.shape
        pos = self.pos if self.pos.shape[-2:] == (h, w) else F.interpolate(self.pos, (h, w), mode="bilinear")
        pos = pos.flatten(2).transpose(1, 2)
        mt = F.avg_pool2d(t_mask, PATCH).flatten(2).transpose(1, 2)  # (N, T, 1) mask share per patch
        t = self.proj_t(t_tok.flatten(2).transpose(1, 2)) + pos + mt * self.mask_emb
        c = self.proj_c(c_tok.flatten(2).transpose(1, 2)) + pos
        for bt, bc in zip(self.branch_t, self.branch_c):
            t, c = bt(t, c), bc(c, t)
        t, c = self.norm_t(t), self.norm_c(c)
        q = F.normalize(self.key_t(t), dim=-1)
        k = F.normalize(self.key_c(c), dim=-1)
        return torch.bmm(q, k.transpose(1, 2)) * self.log_scale.exp(), t, mt

    def forward(self, template_tokens, crop_tokens, template_mask):
        N, _, h, w = template_tokens.shape
        logits, t, mt = self.correlation(template_tokens, crop_tokens, template_mask)
        dev = logits.device
        ys, xs = torch.meshgrid(torch.arange(h, device=dev, dtype=torch.float32),
                                torch.arange(w, device=dev, dtype=torch.float32), indexing="ij")
        centers = torch.stack([xs.flatten(), ys.flatten()], -1)  # (T, 2) in patches
        prob = logits.softmax(-1)
        hard = (logits >= logits.max(-1, keepdim=True).values).float()
        best = (hard / hard.sum(-1, keepdim=True)) @ centers  # (N, T, 2) best crop patch
        near = ((centers[None, None] - best[:, :, None]).abs().amax(-1) <= 1.0).float()
        pw = prob * near
        mass = pw.sum(-1, keepdim=True)
        pos = (pw / mass.clamp_min(1e-6)) @ centers
        stats = torch.cat([prob.amax(-1, keepdim=True), mass, mt], -1)
        out = self.head(torch.cat([t, stats], -1))  # (N, T, 8)
        flow_p = (pos - centers[None] + out[..., :2]) * PATCH  # px at the patch centres
        J = out[..., 2:6]  # d flow / d pixel, row-major 2x2
        cpx = centers * PATCH + (PATCH - 1) / 2.0  # patch centre in pixels
        A = flow_p - torch.stack([J[..., 0] * cpx[:, 0] + J[..., 1] * cpx[:, 1],
                                  J[..., 2] * cpx[:, 0] + J[..., 3] * cpx[:, 1]], -1)
        fields = torch.cat([A, J, out[..., 6:8]], -1).transpose(1, 2).reshape(N, 8, h, w)
        return fields, logits

    @staticmethod
    def dense(fields):
        """(N, 8, h, w) patch fields -> flow (N, 2, H, W), visibility and certainty logits (N, 1, H, W)."""
        N, _, h, w = fields.shape
        up = F.interpolate(fields, scale_factor=PATCH, mode="bilinear", align_corners=False)
        H, W = h * PATCH, w * PATCH
        py, px = torch.meshgrid(torch.arange(H, device=fields.device, dtype=torch.float32),
                                torch.arange(W, device=fields.device, dtype=torch.float32), indexing="ij")
        fx = up[:, 0] + up[:, 2] * px + up[:, 3] * py
        fy = up[:, 1] + up[:, 4] * px + up[:, 5] * py
        return torch.stack([fx, fy], 1), up[:, 6:7], up[:, 7:8]

    @staticmethod
    def sampled(fields, xy):
        """The same at pixels ``xy`` (N, P, 2) only (training): (N, P, 2) flow, (N, P) two logits."""
        N, _, h, w = fields.shape
        g = (2.0 * (xy + 0.5) / torch.tensor([w * PATCH, h * PATCH], dtype=xy.dtype) - 1.0)[:, :, None]
        v = F.grid_sample(fields, g, mode="bilinear", padding_mode="border", align_corners=False)[..., 0]
        x, y = xy[..., 0], xy[..., 1]
        flow = torch.stack([v[:, 0] + v[:, 2] * x + v[:, 3] * y, v[:, 1] + v[:, 4] * x + v[:, 5] * y], -1)
        return flow, v[:, 6], v[:, 7]


class FineHead(nn.Module):
    """Pixel-level refinement below one patch (issue 32): a small siamese CNN turns each image
    (instance-normalised RGB, so global light and colour casts cancel) into stride-2 features;
    every template pixel compares its feature with a (2r+1)^2 window of crop features around its
    coarse match (steps of 2 px) and moves by the soft-argmax of the window.  The coarse flow is an
    input (no gradient flows back into it)."""

    def __init__(self, channels: int = 24, radius: int = 3):
        super().__init__()
        self.config = dict(channels=channels, radius=radius)
        self.norm = nn.InstanceNorm2d(3)
        self.cnn = nn.Sequential(nn.Conv2d(3, channels, 5, stride=2, padding=2), nn.GELU(),
                                 nn.Conv2d(channels, channels, 3, padding=1), nn.GELU(),
                                 nn.Conv2d(channels, channels, 3, padding=2, dilation=2))
        self.log_scale = nn.Parameter(torch.tensor(1.0))
        r = torch.arange(-radius, radius + 1, dtype=torch.float32) * 2.0
        oy, ox = torch.meshgrid(r, r, indexing="ij")
        self.register_buffer("offsets", torch.stack([ox.flatten(), oy.flatten()], -1), persistent=False)  # (K, 2) px

    def features(self, image):
        return F.normalize(self.cnn(self.norm(image)), dim=1)

    @staticmethod
    def _sample(feat, xy, size):
        """Bilinear ``feat`` (N, C, h, w) of a stride-2 map at image pixels ``xy`` (N, P, K, 2) -> (N, P, K, C)."""
        g = 2.0 * (xy + 0.5) / torch.tensor([size[1], size[0]], dtype=xy.dtype) - 1.0
        return F.grid_sample(feat, g, mode="bilinear", padding_mode="zeros", align_corners=False).permute(0, 2, 3, 1)

    def forward(self, template_image, crop_image, xy, coarse):
        """``xy`` (N, P, 2) template pixels, ``coarse`` (N, P, 2) their coarse flow -> refined flow (N, P, 2)."""
        size = template_image.shape[-2:]
        ft, fc = self.features(template_image), self.features(crop_image)
        coarse = coarse.detach()
        t = self._sample(ft, xy[:, :, None], size)  # (N, P, 1, C)
        c = self._sample(fc, (xy + coarse)[:, :, None] + self.offsets[None, None], size)  # (N, P, K, C)
        prob = ((t * c).sum(-1) * self.log_scale.exp() * 10.0).softmax(-1)  # (N, P, K)
        return coarse + prob @ self.offsets

    def dense(self, template_image, crop_image, flow):
        """Refine a dense coarse ``flow`` (N, 2, H, W) at every second pixel, upsampled back to (N, 2, H, W)."""
        N, _, H, W = flow.shape
        ys, xs = torch.meshgrid(torch.arange(0, H, 2, dtype=torch.float32) + 0.5,
                                torch.arange(0, W, 2, dtype=torch.float32) + 0.5, indexing="ij")
        h, w = ys.shape
        xy = torch.stack([xs.flatten(), ys.flatten()], -1)[None].expand(N, -1, -1)
        g = (2.0 * (xy + 0.5) / torch.tensor([W, H], dtype=torch.float32) - 1.0)[:, :, None]
        coarse = F.grid_sample(flow, g, mode="bilinear", padding_mode="border", align_corners=False)[..., 0]
        fine = self.forward(template_image, crop_image, xy, coarse.transpose(1, 2))
        delta = (fine - coarse.transpose(1, 2)).transpose(1, 2).reshape(N, 2, h, w)
        return flow + F.interpolate(delta, size=(H, W), mode="bilinear", align_corners=False)


class GoTrackModel(nn.Module):
    """What is trained and exported: the decoder (``net``) and, when ``fine`` (its settings) is
    given, a :class:`FineHead` (``fine``); ``config`` rebuilds it (``GoTrackModel(**config)``)."""

    def __init__(self, fine: dict | None = None, **decoder):
        super().__init__()
        self.net = GoTrackDecoder(**decoder)
        self.fine = FineHead(**fine) if fine is not None else None
        self.config = dict(self.net.config, fine=self.fine.config if self.fine is not None else None)


class Exported(nn.Module):
    """The ONNX graph: tokens + mask (+ both images when there is a fine head) -> dense flow,
    visibility and certainty logits (parameter names ``net.*`` / ``fine.*`` as in GoTrackModel)."""

    def __init__(self, model: GoTrackModel):
        super().__init__()
        self.net, self.fine = model.net, model.fine

    def forward(self, template_tokens, crop_tokens, template_mask, template_image=None, crop_image=None):
        fields, _ = self.net(template_tokens, crop_tokens, template_mask)
        flow, vis, cert = self.net.dense(fields)
        if self.fine is not None:
            flow = self.fine.dense(template_image, crop_image, flow)
        return flow, vis, cert
