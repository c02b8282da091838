"""AmpAttention: differential-amplifier-inspired multi-head attention (RVAF paper §III-C).

Each of the H heads ("differential pairs") computes two softmax maps of half-head width e over
one shared value of width 2e, A2 and A1, and outputs A_diff = A2 − λ·A1; the common mode
A_cm = (A1 + A2)/2 feeds only the CMRR loss (see ``cmrr.py``). Each head's output is normalised
by an RMSNorm over its 2e channels, scaled by (1 − λ_init), and the heads are concatenated and
projected back to the model width.

Parameters and their layout follow the Differential Transformer's reference implementation
(microsoft/unilm, ``Diff-Transformer/multihead_diffattn.py``): bias-free ``q_proj``, ``k_proj``,
``v_proj``, ``out_proj``; ``lambda_q1``, ``lambda_k1``, ``lambda_q2``, ``lambda_k2`` of width e;
``subln`` (RMSNorm, eps 1e-5). q and k are viewed as (b, n, 2H, e) and v as (b, n, H, 2e), so
maps 2h and 2h+1 form pair h. Weights trained with that code load with ``load_state_dict``.
Deviations from it: no rotary embedding and no causal mask by default (RVAF attends over image
patches and text with learned position embeddings); ``is_causal=True`` restores the mask.

The paper's text splits Q into two halves [Q1; Q2] (eq. 3); the reference interleaves the two
maps of each pair instead. The two are the same model up to a permutation of W^Q and W^K rows;
we keep the reference's layout so that its checkpoints load.

Axes: b batch, n queries, m keys, d model width, h pairs, g maps (2h), e half-head width.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from ampattention.attend import (
    SdpaStrategy,
    differential_maps_reference,
    differential_maps_sdpa,
    standard_attention_reference,
    standard_attention_sdpa,
)
from ampattention.cmrr import CmrrRecorder, cmrr_hinge
from ampattention.lambda_schedule import differential_lambda, lambda_init_for_depth
from ampattention.masks import combine_masks, query_validity
from ampattention.shared_softmax import differential_pairs_shared_softmax

Variant = Literal["amp", "amp_no_cmrr", "standard"]
# Which code computes the attention maps and their products with the values:
# "shared_softmax" is this package's kernel (each softmax once for the full-width value; see
# shared_softmax.py); "sdpa_pad_qk", "sdpa_full_value" and "sdpa_split_value" feed
# torch's scaled_dot_product_attention in the three ways of attend.py; "reference" computes the
# maps explicitly (readable, materialises them); "auto" takes "shared_softmax" on the CPU and
# "sdpa_pad_qk" elsewhere. With dropout on the maps, "auto" and "shared_softmax" run
# "sdpa_pad_qk" (the kernel has no dropout); with need_weights every kernel runs "reference".
Kernel = Literal[
    "auto", "shared_softmax", "sdpa_pad_qk", "sdpa_full_value", "sdpa_split_value", "reference"
]
KERNELS: tuple[Kernel, ...] = (
    "auto", "shared_softmax", "sdpa_pad_qk", "sdpa_full_value", "sdpa_split_value", "reference"
)  # fmt: skip
_SDPA_STRATEGY: dict[Kernel, SdpaStrategy] = {
    "sdpa_pad_qk": "pad_qk",
    "sdpa_full_value": "full_value",
    "sdpa_split_value": "split_value",
}
VARIANTS: tuple[str, ...] = ("amp", "amp_no_cmrr", "standard")


class AmpAttention(CmrrRecorder, nn.Module):
    """Batch-first AmpAttention layer.

    Args:
        dim: model width d (input and output).
        heads: number of differential pairs H, half the heads of the standard attention this
            layer replaces, so that the half-head width e = d / (2H) equals that attention's head
            width. With ``variant="standard"`` the layer is plain attention with 2H heads of
            width e.
        depth: 0-based index of the layer in its model, sets λ_init = 0.8 − 0.6·exp(−0.3·depth).
        variant: ``"amp"`` (differential attention, records the CMRR term), ``"amp_no_cmrr"``
            (differential only) or ``"standard"`` (multi-head attention of the same width and
            head width): the paper's Table II rows 1–3.
        dropout: dropout probability on the attention maps, in training mode.
        bias: whether the four projections have a bias (the reference has none).
        kdim, vdim: width of the context that keys and values are computed from (default d).
        lambda_init: override of the depth schedule.
        kernel: which code computes the maps (see ``Kernel`` above): ``"auto"`` (default:
            the shared-softmax kernel on the CPU, SDPA with q and k padded elsewhere),
            ``"shared_softmax"``, ``"sdpa_pad_qk"``, ``"sdpa_full_value"``,
            ``"sdpa_split_value"`` or ``"reference"`` (explicit softmax). ``variant="standard"``
            runs SDPA for every kernel but ``"reference"``.
    """

    def __init__(
        self,
        dim: int,
        heads: int,
        *,
        depth: int = 0,
        variant: Variant = "amp",
        dropout: float = 0.0,
        bias: bool = False,
        kdim: int | None = None,
        vdim: int | None = None,
        lambda_init: float | None = None,
        kernel: Kernel = "auto",
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
        if heads < 1 or dim < 1 or dim % (2 * heads) != 0:
            raise ValueError(
                f"dim must be a positive multiple of 2·heads (two maps per differential pair); "
                f"got dim={dim}, heads={heads}"
            )
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {dropout}")
        if kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {KERNELS}, got {kernel!r}")
        self.dim = dim
        self.heads = heads
        self.head_dim = dim // heads // 2  # e: half-head width
        self.depth = depth
        self.variant: Variant = variant
        self.dropout = dropout
        self.kernel: Kernel = kernel
        self.lambda_init = lambda_init_for_depth(depth) if lambda_init is None else lambda_init

        self.q_proj = nn.Linear(dim, dim, bias=bias, device=device, dtype=dtype)
        self.k_proj = nn.Linear(kdim or dim, dim, bias=bias, device=device, dtype=dtype)
        self.v_proj = nn.Linear(vdim or dim, dim, bias=bias, device=device, dtype=dtype)
        self.out_proj = nn.Linear(dim, dim, bias=bias, device=device, dtype=dtype)
        if variant != "standard":
            e = self.head_dim
            self.lambda_q1 = nn.Parameter(torch.empty(e, device=device, dtype=dtype))
            self.lambda_k1 = nn.Parameter(torch.empty(e, device=device, dtype=dtype))
            self.lambda_q2 = nn.Parameter(torch.empty(e, device=device, dtype=dtype))
            self.lambda_k2 = nn.Parameter(torch.empty(e, device=device, dtype=dtype))
            self.subln = nn.RMSNorm(
                2 * e, eps=1e-5, elementwise_affine=True, device=device, dtype=dtype
            )
            self.reset_lambda()

    def reset_lambda(self) -> None:
        """Draw the λ vectors from N(0, 0.1), as the reference does."""
        for name in ("lambda_q1", "lambda_k1", "lambda_q2", "lambda_k2"):
            nn.init.normal_(getattr(self, name), mean=0.0, std=0.1)

    @property
    def maps(self) -> int:
        """Number of softmax maps per forward: 2H for every variant."""
        return 2 * self.heads

    def current_lambda(self) -> torch.Tensor:
        """λ of this layer as a 0-dim tensor of float32 at least (differential variants only).

        Without autograd (inference) the value is cached until one of the four λ vectors
        changes (an optimiser step or a load bumps their version counters): computing it is
        six small calls, a tenth of the layer's time at batch 1.
        """
        if self.variant == "standard":
            raise AttributeError("variant='standard' has no λ")
        vectors = (self.lambda_q1, self.lambda_k1, self.lambda_q2, self.lambda_k2)
        if torch.is_grad_enabled() and any(v.requires_grad for v in vectors):
            return differential_lambda(*vectors, self.lambda_init)
        key = (*(v._version for v in vectors), *(v.data_ptr() for v in vectors), self.lambda_init)
        cached = self.__dict__.get("_lambda_cache")
        if cached is None or cached[0] != key:
            cached = (key, differential_lambda(*vectors, self.lambda_init).detach())
            self.__dict__["_lambda_cache"] = cached
        return cached[1]

    def extra_repr(self) -> str:
        return (
            f"dim={self.dim}, heads={self.heads}, head_dim={self.head_dim}, "
            f"variant={self.variant!r}, depth={self.depth}, lambda_init={self.lambda_init:.4f}, "
            f"kernel={self.kernel!r}"
        )

    def forward(
        self,
        x: torch.Tensor,
        context: torch.Tensor | None = None,
        key_padding_mask: torch.Tensor | None = None,
        attn_mask: torch.Tensor | None = None,
        *,
        is_causal: bool = False,
    ) -> torch.Tensor:
        """Attend from ``x`` (b, n, d) to ``context`` (b, m, kdim), or to ``x`` itself.

        Masks follow ``torch.nn.MultiheadAttention`` (see ``masks.py``): boolean True marks
        what may not be attended to; float masks are added to the scores. Returns (b, n, d).
        """
        source = x if context is None else context
        output, _ = self.attend(
            x,
            source,
            source,
            key_padding_mask=key_padding_mask,
            attn_mask=attn_mask,
            is_causal=is_causal,
            need_weights=False,
            self_attention=context is None,
        )
        return output

    def attend(
        self,
        query: torch.Tensor,
        key: torch.Tensor,
        value: torch.Tensor,
        *,
        key_padding_mask: torch.Tensor | None = None,
        attn_mask: torch.Tensor | None = None,
        is_causal: bool = False,
        need_weights: bool = False,
        self_attention: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """General form with separate key and value inputs, batch first.

        Returns the output (b, n, d) and, when ``need_weights``, the attention maps: the
        differential maps P(2h) − λ·P(2h+1) (b, H, n, m), or for ``variant="standard"`` the
        softmax maps (b, 2H, n, m). Weights come from the reference path, which materialises
        them.
        """
        if query.dim() != 3 or key.dim() != 3 or value.dim() != 3:
            raise ValueError(
                "query, key and value must be batch-first (b, n, d) tensors, got shapes "
                f"{tuple(query.shape)}, {tuple(key.shape)}, {tuple(value.shape)}"
            )
        b, n, _ = query.shape
        m = key.shape[1]
        g, e = self.maps, self.head_dim
        only_causal = is_causal and key_padding_mask is None and attn_mask is None
        mask = combine_masks(
            batch=b,
            maps=g,
            queries=n,
            keys=m,
            dtype=query.dtype if not torch.is_autocast_enabled() else self._compute_dtype(query),
            device=query.device,
            key_padding_mask=key_padding_mask,
            attn_mask=attn_mask,
            is_causal=is_causal and not only_causal,
        )
        dropout_p = self.dropout if self.training else 0.0
        use_reference = self.kernel == "reference" or need_weights

        if self_attention and query is key and key is value:
            projected = self._project_all(query)  # (b, n, 3d): q, k, v side by side
            q_flat, k_flat, v_flat = projected.split(self.dim, dim=-1)
        else:
            q_flat, k_flat, v_flat = self.q_proj(query), self.k_proj(key), self.v_proj(value)
        q = q_flat.view(b, n, g, e)  # token-major (b, n, g, e)
        k = k_flat.view(b, m, g, e)  # (b, m, g, e)

        if self.variant == "standard":
            q, k = q.transpose(1, 2), k.transpose(1, 2)  # (b, g, n|m, e)
            v = v_flat.view(b, m, g, e).transpose(1, 2)  # (b, g, m, e)
            weights = None
            if use_reference:
                heads_out, weights = standard_attention_reference(
                    q, k, v, mask=mask, is_causal=only_causal, dropout_p=dropout_p
                )
            else:
                heads_out = standard_attention_sdpa(
                    q, k, v, mask=mask, is_causal=only_causal, dropout_p=dropout_p
                )
            merged = heads_out.transpose(1, 2).reshape(b, n, self.dim)  # (b, n, d)
            self.last_cmrr = None
            return self.out_proj(merged), weights

        v = v_flat.view(b, m, self.heads, 2 * e)  # (b, m, h, 2e)
        lam = self.current_lambda()
        record_cmrr = self.variant == "amp" and torch.is_grad_enabled()
        probs = None
        query_weights = query_validity(key_padding_mask, self_attention) if record_cmrr else None
        if not use_reference and self._shared_softmax_applies(query, dropout_p):
            # One kernel for the maps, D = A2 − λ·A1, the CMRR term and the head's RMSNorm.
            heads_out, self.last_cmrr = differential_pairs_shared_softmax(
                q,
                k,
                v,
                lam,
                mask=mask,
                is_causal=only_causal,
                cmrr=record_cmrr,
                query_weights=query_weights,
                norm_weight=self.subln.weight,
                norm_eps=self._norm_eps(),
                output_scale=1.0 - self.lambda_init,
            )  # (b, n, h, 2e)
            del q, k, v  # the kernel keeps copies of its own
            return self.out_proj(heads_out.reshape(b, n, self.dim)), None
        q, k, v = q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2)  # pair-major
        if use_reference:
            maps_out, probs = differential_maps_reference(
                q, k, v, mask=mask, is_causal=only_causal, dropout_p=dropout_p
            )
        else:
            maps_out = differential_maps_sdpa(
                q,
                k,
                v,
                mask=mask,
                is_causal=only_causal,
                dropout_p=dropout_p,
                strategy=self._sdpa_fallback(),
            )
        a2, a1 = maps_out.transpose(1, 3).unbind(dim=2)  # (b, n, h, 2e) each
        differential = a2 - lam.to(maps_out.dtype) * a1
        self.last_cmrr = None
        if record_cmrr:
            common_mode = 0.5 * (a1 + a2)
            self.last_cmrr = cmrr_hinge(
                differential.transpose(1, 2),  # (b, h, n, 2e) views
                common_mode.transpose(1, 2),
                query_weights,
            )

        # The norm runs in its weight's dtype (float32 under autocast), then casts back.
        normed = self.subln(differential.to(self.subln.weight.dtype)).to(differential.dtype)
        heads_out = normed * (1.0 - self.lambda_init)  # (b, n, h, 2e)
        merged = heads_out.reshape(b, n, self.dim)  # (b, n, d)
        weights = None
        if need_weights and probs is not None:
            weights = probs[:, :, 0] - lam.to(probs.dtype) * probs[:, :, 1]  # (b, h, n, m)
        return self.out_proj(merged), weights

    def _project_all(self, x: torch.Tensor) -> torch.Tensor:
        """q, k and v of self-attention in one product with the three projections' weights side
        by side: the same function as three ``Linear`` calls (and the same parameters), one
        matrix product instead of three in each direction."""
        weight = torch.cat([self.q_proj.weight, self.k_proj.weight, self.v_proj.weight])
        bias = None
        if self.q_proj.bias is not None:
            bias = torch.cat([self.q_proj.bias, self.k_proj.bias, self.v_proj.bias])
        return F.linear(x, weight, bias)

    def _shared_softmax_applies(self, query: torch.Tensor, dropout_p: float) -> bool:
        """Whether the shared-softmax kernel (``shared_softmax.py``) runs: asked for, or chosen
        by ``"auto"`` on the CPU; never with dropout on the maps, which it does not implement."""
        if dropout_p > 0.0:
            return False
        if self.kernel == "shared_softmax":
            return True
        return self.kernel == "auto" and query.device.type == "cpu"

    def _norm_eps(self) -> float:
        eps = self.subln.eps
        return float(torch.finfo(self.subln.weight.dtype).eps if eps is None else eps)

    def _sdpa_fallback(self) -> SdpaStrategy:
        """The SDPA strategy of an SDPA kernel, and where the shared-softmax kernel does not
        apply (``"auto"`` off the CPU, or with dropout)."""
        return _SDPA_STRATEGY.get(self.kernel, "pad_qk")

    def _compute_dtype(self, query: torch.Tensor) -> torch.dtype:
        """dtype that projections produce under autocast (the mask must match it for SDPA)."""
        return torch.get_autocast_dtype(query.device.type)
