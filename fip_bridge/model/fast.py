"""``FastFIPStream``: ``FIPStream``'s math, refactored for the run-time step.

A one-frame step of the eager network is ~300 small PyTorch ops, and on one CPU core the
per-op overhead and the weight traffic, not arithmetic, dominate. The weights are rearranged
once so a frame takes ~130 ops; every rewrite is exact algebra (only float rounding
differs), and the products are formed in float64 before rounding once to float32:

- Linear layers with no activation between them are multiplied out: each encoder's last
  layer into its LSTM's input weights, ``W_ih (W x + b) = (W_ih W) x + W_ih b``.
- Whatever depends only on the performer is computed at ``reset``: the body-measurement
  embedding and every bias fold into one gate bias per performer, the skeleton's share of
  each IK stage's first layer into a per-performer bias, the initial leaves into the
  integral decoder's bias.
- An LSTM cell is one matmul over ``[input, h]`` with gates reordered to ``i, f, o, g`` so
  one sigmoid covers three gates.
- Gathers and concatenations become zero-padded weights: both half-body embeddings read one
  ``[leaves, x]`` vector, both half-body read-outs write one vector already in
  ``POSITION_JOINTS`` order, and all six IK stages' frame inputs (joints, rotations) are one
  matmul up front; a stage then adds only its earlier stages' 6D outputs.
- Local rotations are one batched ``G_parent^T G`` with index tables.

``step_core`` is plain tensor code over a weight namespace; ``onnx_export`` traces the same
function, so the eager and ONNX paths are one implementation.
"""

from __future__ import annotations

import copy
import warnings
from types import SimpleNamespace

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..body.joints import (
    IGNORED_JOINTS, LEAF_JOINTS, LOWER_POSITION_JOINTS, NUM_JOINTS, PARENTS, POSITION_JOINTS,
    REGRESSED_JOINTS, UPPER_POSITION_JOINTS,
)
from ..body.rotations import r6d_to_matrix
from .fip import FIP, IK_STAGES, LOWER_SENSORS, UPPER_SENSORS, UPPER_STAGES, MLPIKSolver

N_LEAF = len(LEAF_JOINTS)
_POS = {j: i for i, j in enumerate(POSITION_JOINTS)}


def _linears(seq: nn.Module) -> list[nn.Linear]:
    return [m for m in seq if isinstance(m, nn.Linear)]


def _gate_order(h: int) -> Tensor:
    """PyTorch's gate rows ``i, f, g, o`` -> ``i, f, o, g``."""
    return torch.cat((torch.arange(0, 2 * h), torch.arange(3 * h, 4 * h), torch.arange(2 * h, 3 * h)))


def _fused_lstm(lstm: nn.LSTM, first: nn.Linear | None):
    """Per layer ``(W (in + H, 4H) transposed for addmm, b (4H))``; layer 0 absorbs the
    linear layer ``first`` that feeds it (``None``: the input is fed as is)."""
    h, out = lstm.hidden_size, []
    perm = _gate_order(h)
    for k in range(lstm.num_layers):
        w_ih, w_hh = getattr(lstm, f"weight_ih_l{k}"), getattr(lstm, f"weight_hh_l{k}")
        b = getattr(lstm, f"bias_ih_l{k}") + getattr(lstm, f"bias_hh_l{k}")
        if k == 0 and first is not None:
            b = b + w_ih @ first.bias
            w_ih = w_ih @ first.weight
        out.append((torch.cat((w_ih, w_hh), 1)[perm].t().contiguous(), b[perm].contiguous()))
    return out


def _cell(w: Tensor, b: Tensor, x: Tensor, h: Tensor, c: Tensor, n: int) -> tuple[Tensor, Tensor]:
    """One LSTM step on fused weights; ``b`` is (4H) or per performer (B, 4H)."""
    sig, g = torch.addmm(b, torch.cat((x, h), 1), w).split((3 * n, n), 1)
    i, f, o = torch.sigmoid(sig).split((n, n, n), 1)   # static sizes: one ONNX Split
    c = torch.addcmul(f * c, i, torch.tanh(g))
    return o * torch.tanh(c), c


def _local_tables() -> tuple[Tensor, Tensor]:
    """Index tables into ``[identity, 15 globals]`` giving each of the 24 joints' parent
    and own global rotation; root and not-estimated joints use identity twice (-> I)."""
    reg = {j: i + 1 for i, j in enumerate(REGRESSED_JOINTS)}
    own, par = [], []
    for j in range(NUM_JOINTS):
        fixed = j == 0 or j in IGNORED_JOINTS
        own.append(0 if fixed else reg[j])
        par.append(0 if fixed or PARENTS[j] == 0 else reg[PARENTS[j]])
    return torch.tensor(own), torch.tensor(par)


def _f32(obj):
    if isinstance(obj, Tensor):
        return obj.float().contiguous() if obj.is_floating_point() else obj
    if isinstance(obj, (list, tuple)):
        return type(obj)(_f32(o) for o in obj)
    return obj


@torch.no_grad()
def prepare(model: FIP) -> SimpleNamespace:
    """The model's weights rearranged for ``step_core``. The products are formed in float64
    and rounded once to float32, so the only differences from the eager network are the
    run-time summation order. ``w.reset`` keeps what ``context`` needs in float64."""
    m64 = copy.deepcopy(model).double()
    w64 = _prepare(m64)
    w = SimpleNamespace(**{k: _f32(v) for k, v in vars(w64).items()})
    w.reset = SimpleNamespace(
        half_embed=[hb.measurement_embedding if hb.fusion == "add" else None
                    for hb in w64.half_model],
        half_concat=[(hb.measurement_embedding, _linears(hb.data_embedding)[0].weight
                      [:, -128:].detach()) if hb.fusion == "concat" else None
                     for hb in w64.half_model],
        emb_bias=w64.emb[1], emb_n=w64.emb_n,
        half_wih=[hb.lstm.weight_ih_l0.detach() for hb in w64.half_model],
        half_bias=[l[0][1] for l in w64.half_lstm], leaf_bias=w64.dec[-1][1],
        ik_h0=w64.ik_h0, ik_b=w64.ik_b)
    w.half_model = None
    return w


def _prepare(model: FIP) -> SimpleNamespace:
    w = SimpleNamespace()
    cfg = model.config
    w.shared = cfg.get("shared_integral", True)
    w.rows = N_LEAF if w.shared else 1            # integral rows per performer
    integ = model.integral
    enc, dec = _linears(integ.encoder), _linears(integ.decoder)
    w.enc = [(l.weight.t().contiguous(), l.bias.clone()) for l in enc[:-1]]
    w.int_lstm = _fused_lstm(integ.lstm, enc[-1])
    w.int_h = integ.lstm.hidden_size
    w.dec = [(l.weight.t().contiguous(), l.bias.clone()) for l in dec]

    # half-body embeddings' first layers, both reading feat = [leaves (15), x (60)]
    def embed_cols(sensors):
        cols = [3 * s + k for s in sensors for k in range(3)]            # leaf xyz
        cols += [15 + 12 * s + 3 + k for s in sensors for k in range(9)]  # sensor rotation
        return cols
    halves = ((model.upper, UPPER_SENSORS), (model.lower, LOWER_SENSORS))
    w.emb_n = [_linears(hb.data_embedding)[0].out_features for hb, _ in halves]
    dt = integ.lstm.weight_ih_l0.dtype
    w_emb = torch.zeros(sum(w.emb_n), 75, dtype=dt)
    b_emb, row = [], 0
    for (hb, sensors), n in zip(halves, w.emb_n):
        first = _linears(hb.data_embedding)[0]
        cols = embed_cols(sensors)   # a concatenated body embedding follows: folded at reset
        w_emb[row:row + n, cols] = first.weight[:, :len(cols)]
        b_emb.append(first.bias)
        row += n
    w.emb = (w_emb.t().contiguous(), torch.cat(b_emb))
    w.half_lstm = [_fused_lstm(hb.lstm, _linears(hb.data_embedding)[1]) for hb, _ in halves]
    w.half_h = [hb.lstm.hidden_size for hb, _ in halves]
    w.half_model = [hb for hb, _ in halves]   # measurement embeddings, used at reset

    # half-body decoders: first layers apart, second layers into POSITION_JOINTS order
    w.hdec1 = [(_linears(hb.decoder)[0].weight.t().contiguous(), _linears(hb.decoder)[0].bias.clone())
               for hb, _ in halves]
    n_mid = [_linears(hb.decoder)[1].in_features for hb, _ in halves]
    w_out, b_out, col = torch.zeros(sum(n_mid), 57, dtype=dt), torch.zeros(57, dtype=dt), 0
    for (hb, _), joints, n in zip(halves, (UPPER_POSITION_JOINTS, LOWER_POSITION_JOINTS), n_mid):
        last = _linears(hb.decoder)[1]
        rows = [3 * _POS[j] + k for j in joints for k in range(3)]
        w_out[col:col + n, rows] = last.weight.t()
        b_out[rows] = last.bias
        col += n
    w.hdec2 = (w_out.contiguous(), b_out)
    _prepare_ik(w, model)
    w.local_own, w.local_par = _local_tables()
    w.eye = torch.eye(3).expand(1, 1, 3, 3)
    return w


def _prepare_ik(w: SimpleNamespace, model: FIP) -> None:
    """IK stage k: ``pre_k = P_k + [out_0 .. out_k-1] Wp_k``, ``out_k = leaky(pre_k) V_k + c_k``
    where ``P = q Wq + const`` for all stages at once, ``q = [joints (57), x (60)]`` (the
    zero-padded gather of each stage's frame inputs) and ``const`` is the skeleton's share
    plus the first-layer biases, formed at ``reset``."""
    tree = not isinstance(model.ik, MLPIKSolver)
    stages = IK_STAGES if tree else (REGRESSED_JOINTS,)
    nets = list(model.ik.stages) if tree else [model.ik.net]
    up_rows = [_POS[j] for j in UPPER_POSITION_JOINTS]
    first = [_linears(n)[0] for n in nets]
    last = [_linears(n)[1] for n in nets]
    hid = [l.out_features for l in first]
    w.ik_hidden = hid
    dt = first[0].weight.dtype
    wq = torch.zeros(sum(hid), 117, dtype=dt)   # frame part: joints (57) and rotations (60 of x)
    wh0 = torch.zeros(sum(hid), 57, dtype=dt)   # skeleton part, applied at reset
    bconst = torch.zeros(sum(hid), dtype=dt)
    w.ik_prev, w.ik_out = [], []
    row = 0
    for k, (lin, n) in enumerate(zip(first, hid)):
        if tree and k < UPPER_STAGES:   # [h0_u (39), joints_u (39), rots_u (27), earlier 6D]
            jc = [3 * r + i for r in up_rows for i in range(3)]
            rc = [57 + 12 * s + 3 + i for s in UPPER_SENSORS for i in range(9)]
        else:                           # [h0 (57), joints (57), rots (45), earlier 6D]
            jc, rc = list(range(57)), [57 + 12 * s + 3 + i for s in range(N_LEAF) for i in range(9)]
        nb, wt = len(jc), lin.weight
        wh0[row:row + n, jc] = wt[:, :nb]
        wq[row:row + n, jc] = wt[:, nb:2 * nb]
        wq[row:row + n, rc] = wt[:, 2 * nb:2 * nb + len(rc)]
        bconst[row:row + n] = lin.bias
        w.ik_prev.append(wt[:, 2 * nb + len(rc):].t().contiguous() if k else None)
        w.ik_out.append((last[k].weight.t().contiguous(), last[k].bias.clone()))
        row += n
    w.ik_q = wq.t().contiguous()
    w.ik_h0 = wh0.t().contiguous()
    w.ik_b = bconst
    order = [j for st in stages for j in st]
    w.ik_perm = torch.tensor([6 * order.index(j) + i for j in REGRESSED_JOINTS for i in range(6)])


@torch.no_grad()
def context(w: SimpleNamespace, model: FIP, measurements: Tensor, initial_pose: Tensor) -> list[Tensor]:
    """Per-performer constants ``[leaf bias (B*rows, 3), upper gate bias (B, 4H),
    lower gate bias (B, 4H), IK bias (B, sum hidden), half-body embedding bias (B, sum n)]``
    (plus ``FIP.encode``'s dict). The body code enters as biases: a concatenated measurement
    embedding into the data embedding's first layer, a summed one into the LSTM gates."""
    ctx = model.encode(measurements, initial_pose)     # as FIPStream, in float32
    r, b = w.reset, measurements.shape[0]
    leaf = ctx["initial_leaves"].double().reshape(b * w.rows, 3 * N_LEAF // w.rows) + r.leaf_bias
    gates = []
    for embed, w_ih, bias, h in zip(r.half_embed, r.half_wih, r.half_bias, w.half_h):
        # layer-0 gate bias already holds W_ih b_second + b_ih + b_hh; add W_ih m(code)
        bias = bias.expand(b, -1)
        if embed is not None:
            bias = bias + (embed(ctx["code"].double()) @ w_ih.t())[:, _gate_order(h)]
        gates.append(bias)
    emb = [torch.zeros(b, n, dtype=torch.float64) if cat is None
           else cat[0](ctx["code"].double()) @ cat[1].t() for cat, n in zip(r.half_concat, r.emb_n)]
    emb = r.emb_bias + torch.cat(emb, 1)
    ik = torch.addmm(r.ik_b, ctx["skeleton"].double(), r.ik_h0)
    return _f32([leaf, gates[0], gates[1], ik, emb]), ctx


def zero_state(w: SimpleNamespace, batch: int) -> list[Tensor]:
    """``[h, c]`` per LSTM layer: integral (2 layers), upper (2), lower (2)."""
    out = []
    for rows, h, layers in ((batch * w.rows, w.int_h, len(w.int_lstm)),
                            (batch, w.half_h[0], len(w.half_lstm[0])),
                            (batch, w.half_h[1], len(w.half_lstm[1]))):
        out += [torch.zeros(rows, h) for _ in range(2 * layers)]
    return out


def step_core(w, x: Tensor, ctx: list[Tensor], state: list[Tensor], local: bool = True):
    """One frame ``x (B, 5, 12)`` -> ``(leaves (B, 15), joints (B, 57), global (B, 15, 3, 3),
    local (B, 24, 3, 3) or None, new state)``; ``ctx`` from :func:`context`."""
    b = x.shape[0]
    leaf_bias, up_bias, low_bias, ik_bias, emb_bias = ctx
    new: list[Tensor] = []
    # shared integral regressor: one row per sensor
    z = x.reshape(-1, 60 // w.rows)   # -1: see onnx_export.pack_state
    for wt, bias in w.enc:
        z = F.leaky_relu(torch.addmm(bias, z, wt))
    si = 0
    for wt, bias in w.int_lstm:
        z, c = _cell(wt, bias, z, state[si], state[si + 1], w.int_h)
        new += [z, c]
        si += 2
    for wt, bias in w.dec[:-1]:
        z = F.leaky_relu(torch.addmm(bias, z, wt))
    leaves = torch.addmm(leaf_bias, z, w.dec[-1][0]).reshape(-1, 3 * N_LEAF)
    # half-body regressors
    flat = x.reshape(-1, 60)
    a = F.leaky_relu(torch.addmm(emb_bias, torch.cat((leaves, flat), 1), w.emb[0]))
    mids, col = [], 0
    for half, (n, h, gbias) in enumerate(zip(w.emb_n, w.half_h, (up_bias, low_bias))):
        z = a[:, col:col + n]
        col += n
        for layer, (wt, bias) in enumerate(w.half_lstm[half]):
            z, c = _cell(wt, gbias if layer == 0 else bias, z, state[si], state[si + 1], h)
            new += [z, c]
            si += 2
        mids.append(F.leaky_relu(torch.addmm(w.hdec1[half][1], z, w.hdec1[half][0])))
    joints = torch.addmm(w.hdec2[1], torch.cat(mids, 1), w.hdec2[0])
    # tree IK
    parts = torch.addmm(ik_bias, torch.cat((joints, flat), 1), w.ik_q).split(w.ik_hidden, 1)
    outs: list[Tensor] = []
    for pre, wp, (wo, bo) in zip(parts, w.ik_prev, w.ik_out):
        if outs:
            pre = torch.addmm(pre, torch.cat(outs, 1) if len(outs) > 1 else outs[0], wp)
        outs.append(torch.addmm(bo, F.leaky_relu(pre), wo))
    r6 = torch.cat(outs, 1).index_select(1, w.ik_perm) if len(outs) > 1 else outs[0]
    glob = r6d_to_matrix(r6.reshape(-1, len(REGRESSED_JOINTS), 6))
    loc = None
    if local:
        if torch.jit.is_tracing():   # exporting: the batch is dynamic; 0 g + I is I, exactly,
            eye = glob[:, :1] * 0.0 + torch.eye(3)   # and exports as 2 nodes (expand(b) as 5)
        else:
            eye = w.eye if w.eye.shape[0] == b else torch.eye(3).expand(b, 1, 3, 3)
        g = torch.cat((eye, glob), 1)
        loc = g[:, w.local_par].transpose(-1, -2) @ g[:, w.local_own]
    return leaves, joints, glob, loc, new


class FastFIPStream:
    """Drop-in for ``FIPStream`` (same ``reset``/``step``/``delay``, same outputs to float
    rounding). ``backend``: ``"torch"`` runs ``step_core`` eagerly; ``"onnxruntime"`` exports
    it in memory at construction (~2 s) and runs one ONNX Runtime call per frame, about
    twice as fast for one performer; ``"onnxruntime-int8"``: the same graph with every LSTM
    layer's product in int8 (``onnx_export.quantize_int8``: not bit-equal, the same
    metrics to the second decimal, a fifth faster at one performer and nearly half at 32);
    ``"auto"`` picks ONNX Runtime (float) when it is installed. ``local_rotations=False``
    (torch backend) skips the 24 local rotations."""

    delay = 0

    def __init__(self, model: FIP, local_rotations: bool = True, backend: str = "auto",
                 threads: int = 1):
        if not isinstance(model, FIP):
            raise TypeError(f"FastFIPStream runs FIP models, not {type(model).__name__}")
        if model.training:
            raise ValueError("put the model in eval() first (dropout)")
        if backend not in ("auto", "torch", "onnxruntime", "onnxruntime-int8"):
            raise ValueError(f"backend must be auto, torch, onnxruntime or onnxruntime-int8, "
                             f"not {backend!r}")
        auto = backend == "auto"
        if auto:
            backend = "onnxruntime" if onnxruntime_available() else "torch"
        self.model, self.local, self.backend = model, local_rotations, backend
        self.w = prepare(model)
        self.ctx: list[Tensor] | None = None
        self.state: list[Tensor] | None = None
        self._ort = None
        if backend.startswith("onnxruntime"):
            if not onnxruntime_available():
                raise ImportError(f"backend {backend!r} needs: pip install onnx onnxruntime")
            try:
                self._ort = _ort_stream(model, self.w, threads, backend)
            except Exception as e:  # noqa: BLE001  (auto: any exporter failure -> torch)
                if not auto:
                    raise
                warnings.warn(f"ONNX Runtime backend unavailable ({e}); using torch")
                self.backend = "torch"

    def reset(self, measurements: Tensor, initial_pose: Tensor) -> dict[str, Tensor]:
        if self._ort is not None:
            return self._ort.reset(measurements, initial_pose)
        self.ctx, enc = context(self.w, self.model, measurements.float(), initial_pose.float())
        self.state = zero_state(self.w, measurements.shape[0])
        self.w.eye = torch.eye(3).expand(measurements.shape[0], 1, 3, 3)
        return {"skeleton": enc["skeleton"], "initial_leaves": enc["initial_leaves"]}

    def reset_rows(self, idx, measurements: Tensor, initial_pose: Tensor) -> None:
        """Restart performers ``idx`` only (their context from ``measurements (k, 4)`` and
        ``initial_pose (k, 15, 3, 3)``, zero LSTM state); the other rows run on."""
        if self._ort is not None:
            return self._ort.reset_rows(idx, measurements, initial_pose)
        if self.ctx is None:
            raise RuntimeError("FastFIPStream.reset_rows before reset")
        idx = torch.as_tensor(idx, dtype=torch.long)
        new, _ = context(self.w, self.model, measurements.float(), initial_pose.float())
        b = self.ctx[1].shape[0]
        with torch.inference_mode():  # the states are inference tensors (made by step)
            for t, v in zip(self.ctx, new):  # every tensor is performer-major
                t.view(b, -1, *t.shape[1:])[idx] = v.view(len(idx), -1, *v.shape[1:])
            for t in self.state:
                t.view(b, -1, *t.shape[1:])[idx] = 0.0

    @torch.inference_mode()
    def step(self, x: Tensor) -> dict[str, Tensor]:
        if self._ort is not None:
            return self._ort.step(x)
        if self.ctx is None:
            raise RuntimeError("FastFIPStream.step before reset")
        b = self.ctx[1].shape[0]
        if x.shape != (b, 5, 12):
            raise ValueError(f"expected x ({b}, 5, 12), got {tuple(x.shape)}")
        leaves, joints, glob, loc, self.state = step_core(self.w, x.float(), self.ctx, self.state, self.local)
        out = {"leaf_positions": leaves.reshape(b, N_LEAF, 3), "joint_positions": joints.reshape(b, 19, 3),
               "global_rotations": glob}
        if loc is not None:
            out["local_rotations"] = loc
        return out


# Runners of ``step_core`` on another engine register here, ``name -> (model, w, threads)
# -> runner`` (``onnx_export`` adds "onnxruntime" when the package is imported), so this
# module never imports the exporter that is built on it.
BACKENDS: dict = {}


def _ort_stream(model: FIP, w: SimpleNamespace, threads: int, backend: str = "onnxruntime"):
    if backend not in BACKENDS:  # fip_bridge.model's __init__ imports onnx_export
        raise ImportError(f"the {backend} backend is not registered (import fip_bridge.model)")
    return BACKENDS[backend](model, w, threads)


def onnxruntime_available() -> bool:
    """The ONNX backend is optional: it needs ``onnxruntime`` to run and ``onnx`` for
    torch's exporter (``pip install onnx onnxruntime``)."""
    import importlib.util
    return all(importlib.util.find_spec(m) is not None for m in ("onnx", "onnxruntime"))
