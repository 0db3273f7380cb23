"""Fast Inertial Poser (Xiao et al., Nat. Commun. 2024), rebuilt from the facts in
``shared/docs/fip-reference.md``; one module per paragraph of the paper's method.

Data flow for a performer with measurements ``m = [sex, height, arm, leg]`` (metres) and an
initial pose, over frames ``x (B, T, 5, 12)`` (``fip_bridge.imu.normalization``: per
non-root sensor the root-relative acceleration / 30 then the root-relative rotation,
row-major)::

    body code  b  = [embedding(sex) (3), height, arm, leg]                      (B, 6)
    skeleton   h0 = TPoseRegressor(b)                                          (B, 57)
    leaves     p0 = InitialLeafRegressor(h0, initial pose)                     (B, 5, 3)
    leaves     p  = p0 + SharedIntegralRegressor(x)                            (B, T, 5, 3)
    joints        = HalfBodyRegressor upper / lower ([p, rotations, m(b)])     (B, T, 19, 3)
    rotations     = TreeIKSolver(h0, joints, sensor rotations)                 (B, T, 15, 3, 3)

Everything is in the root (pelvis) sensor's frame with the pelvis at the origin; the
pelvis's global orientation never enters the network and is applied by the caller.

Sensor -> leaf order (the same index ``i`` in ``x[..., i, :]`` and in the leaf outputs):
0 left forearm -> L_wrist (20), 1 right forearm -> R_wrist (21), 2 left shank -> L_ankle
(7), 3 right shank -> R_ankle (8), 4 head -> head (15); i.e. ``LEAF_JOINTS``. The pelvis
sensor (IMU index 5) is the frame, not an input.

Orderings of the outputs: joint positions follow ``POSITION_JOINTS`` (19), rotations
``REGRESSED_JOINTS`` (15), the skeleton is ``skeleton_h0`` flattened (19 x 3).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ..body.joints import (
    IGNORED_JOINTS, LEAF_JOINTS, LOWER_POSITION_JOINTS, NUM_JOINTS, PARENTS, POSITION_JOINTS,
    REGRESSED_JOINTS, UPPER_POSITION_JOINTS,
)
from ..body.kinematics import global_to_local
from ..body.rotations import r6d_to_matrix

NUM_LEAVES = len(LEAF_JOINTS)                  # 5 non-root sensors, one leaf each
UPPER_SENSORS = (0, 1, 4)                      # forearms and head -> wrists and head
LOWER_SENSORS = (2, 3)                         # shanks -> ankles
_POS = {j: i for i, j in enumerate(POSITION_JOINTS)}
_UPPER_ROWS = tuple(_POS[j] for j in UPPER_POSITION_JOINTS)
_LOWER_ROWS = tuple(_POS[j] for j in LOWER_POSITION_JOINTS)
# cat(upper, lower) -> POSITION_JOINTS order
_CAT = UPPER_POSITION_JOINTS + LOWER_POSITION_JOINTS
_TO_POSITION_ORDER = tuple(_CAT.index(j) for j in POSITION_JOINTS)


def mlp(*sizes: int, dropout: float = 0.0) -> nn.Sequential:
    """``MLP(a, b, ..., z)``: Linear layers with LeakyReLU between them, none at the end;
    dropout (if any) after the first activation, as the reference's regressors."""
    layers: list[nn.Module] = []
    for k, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if k < len(sizes) - 2:
            layers.append(nn.LeakyReLU())
            if k == 0 and dropout > 0:
                layers.append(nn.Dropout(dropout))
    return nn.Sequential(*layers)


class TPoseRegressor(nn.Module):
    """Body parameters -> skeleton. Sex is a category, so it is embedded (2 x 3) rather
    than fed as a number; with height, arm and leg length it forms the 6-d body code that
    the half-body regressors also read. Output: the 19 T-pose bone vectors ``h0``."""

    def __init__(self, dropout: float = 0.2):
        super().__init__()
        self.sex_embedding = nn.Embedding(2, 3)
        self.net = mlp(6, 1024, 1024, 57, dropout=dropout)

    def body_code(self, measurements: Tensor) -> Tensor:
        sex = measurements[..., 0].round().clamp(0, 1).long()
        return torch.cat((self.sex_embedding(sex), measurements[..., 1:4]), dim=-1)

    def forward(self, code: Tensor) -> Tensor:
        return self.net(code)


class InitialLeafRegressor(nn.Module):
    """The integral regressor only knows displacements, so the leaves' start positions
    come from the skeleton and the known initial (calibration) pose: 15 root-relative
    global rotations of ``REGRESSED_JOINTS``. Output: 5 leaf positions (B, 5, 3)."""

    def __init__(self, dropout: float = 0.2):
        super().__init__()
        self.net = mlp(57 + 15 * 9, 128, 128, 3 * NUM_LEAVES, dropout=dropout)

    def forward(self, h0: Tensor, initial_pose: Tensor) -> Tensor:
        z = torch.cat((h0, initial_pose.flatten(-3)), dim=-1)
        return self.net(z).unflatten(-1, (NUM_LEAVES, 3))


class SharedIntegralRegressor(nn.Module):
    """Leaf positions by learned integration of each sensor's acceleration and rotation.
    One set of weights serves all five sensors (they are folded into the batch), which is
    the paper's weight sharing; the LSTM carries the integral. Output: each leaf's total
    displacement from its initial position."""

    def __init__(self, hidden: int = 256):
        super().__init__()
        self.encoder = mlp(12, 72, 72, hidden)
        self.lstm = nn.LSTM(hidden, hidden, num_layers=2, batch_first=True)
        self.decoder = mlp(hidden, 72, 72, 3)

    def forward(self, x: Tensor, state=None):
        """``x (B, T, 5, 12)`` -> ``(displacement (B, T, 5, 3), state)``."""
        b, t, s, f = x.shape
        z = self.encoder(x.transpose(1, 2).reshape(b * s, t, f))
        z, state = self.lstm(z, state)
        d = self.decoder(z).reshape(b, s, t, 3).transpose(1, 2)
        return d, state


class JointIntegralRegressor(nn.Module):
    """Ablation ("no shared model", Table 3): one integrator fed all five sensors at once,
    giving the five displacements together; same layer widths as the shared one."""

    def __init__(self, hidden: int = 256):
        super().__init__()
        self.encoder = mlp(12 * NUM_LEAVES, 72, 72, hidden)
        self.lstm = nn.LSTM(hidden, hidden, num_layers=2, batch_first=True)
        self.decoder = mlp(hidden, 72, 72, 3 * NUM_LEAVES)

    def forward(self, x: Tensor, state=None):
        z, state = self.lstm(self.encoder(x.flatten(-2)), state)
        return self.decoder(z).unflatten(-1, (NUM_LEAVES, 3)), state


class HalfBodyRegressor(nn.Module):
    """Joint positions of one half of the body from its leaves and their sensors'
    rotations, conditioned on the body code (a tall person's elbow is further from the
    wrist). As in the paper and the reference (``sub_pose(36 + 128, ...)``), the 128-d
    measurement embedding is *concatenated* with the data before the data embedding, so
    the body changes every feature the LSTM sees. ``shape_fusion="add"`` is the earlier
    variant (the embeddings summed after the data embedding), kept so that checkpoints
    trained with it still load. Output: ``n_joints x 3`` positions."""

    def __init__(self, n_leaves: int, n_joints: int, use_shape: bool = True,
                 shape_fusion: str = "concat"):
        super().__init__()
        if shape_fusion not in ("concat", "add"):
            raise ValueError(f"shape_fusion must be 'concat' or 'add', not {shape_fusion!r}")
        self.n_joints = n_joints
        self.fusion = shape_fusion if use_shape else None
        self.measurement_embedding = mlp(6, 64, 128) if use_shape else None
        extra = 128 if self.fusion == "concat" else 0
        self.data_embedding = mlp(n_leaves * 12 + extra, 64, 128)
        self.lstm = nn.LSTM(128, 128, num_layers=2, batch_first=True)
        self.decoder = mlp(128, 64, n_joints * 3)

    def forward(self, code: Tensor, leaves: Tensor, rotations: Tensor, state=None):
        """``code (B, 6)``, ``leaves (B, T, n, 3)``, ``rotations (B, T, n, 9)`` ->
        ``(positions (B, T, n_joints, 3), state)``."""
        data = torch.cat((leaves.flatten(-2), rotations.flatten(-2)), -1)
        if self.fusion == "concat":
            m = self.measurement_embedding(code)[:, None, :].expand(-1, data.shape[1], -1)
            data = torch.cat((data, m), -1)
        z = self.data_embedding(data)
        if self.fusion == "add":
            z = z + self.measurement_embedding(code)[:, None, :]
        z, state = self.lstm(z, state)
        return self.decoder(z).unflatten(-1, (self.n_joints, 3)), state


# Tree IK stages, leaves towards the root; the first four belong to the upper body.
IK_STAGES: tuple[tuple[int, ...], ...] = (
    (18, 19), (16, 17, 15), (13, 14, 12), (9,), (4, 5, 6), (1, 2, 3),
)
UPPER_STAGES = 4
_UPPER_IN = 3 * len(UPPER_POSITION_JOINTS) * 2 + 9 * len(UPPER_SENSORS)  # bones+joints+rots
_ALL_IN = 57 * 2 + 9 * NUM_LEAVES


def _ik_inputs(h0: Tensor, joints: Tensor, rotations: Tensor) -> tuple[Tensor, Tensor]:
    """(upper-body-only, whole-body) IK features; ``h0`` broadcast over frames."""
    h0 = h0.unflatten(-1, (19, 3)).expand(joints.shape)
    upper = torch.cat((h0[..., _UPPER_ROWS, :].flatten(-2), joints[..., _UPPER_ROWS, :]
                       .flatten(-2), rotations[..., UPPER_SENSORS, :].flatten(-2)), -1)
    whole = torch.cat((h0.flatten(-2), joints.flatten(-2), rotations.flatten(-2)), -1)
    return upper, whole


def _to_regressed_order(stage_joints, r6) -> Tensor:
    """Stage-ordered 6D outputs -> (..., 15, 3, 3) matrices in ``REGRESSED_JOINTS`` order."""
    order = [j for stage in stage_joints for j in stage]
    r6 = r6.unflatten(-1, (len(order), 6))[..., [order.index(j) for j in REGRESSED_JOINTS], :]
    return r6d_to_matrix(r6)


class TreeIKSolver(nn.Module):
    """Per-frame IK along the kinematic tree: a joint's rotation is solved once the ones
    below it are known, each stage an ``MLP(., 128, .)`` fed the bones, joint positions,
    sensor rotations and every earlier stage's 6D output. Upper stages see only upper-body
    data (the legs carry no information about the arms). Output: 15 root-frame global
    rotations (B, T, 15, 3, 3) in ``REGRESSED_JOINTS`` order."""

    def __init__(self):
        super().__init__()
        stages, done = [], 0
        for k, joints in enumerate(IK_STAGES):
            base = _UPPER_IN if k < UPPER_STAGES else _ALL_IN
            stages.append(mlp(base + 6 * done, 128, 6 * len(joints)))
            done += len(joints)
        self.stages = nn.ModuleList(stages)

    def forward(self, h0: Tensor, joints: Tensor, rotations: Tensor) -> Tensor:
        upper, whole = _ik_inputs(h0, joints, rotations)
        outs: list[Tensor] = []
        for k, stage in enumerate(self.stages):
            outs.append(stage(torch.cat([upper if k < UPPER_STAGES else whole] + outs, -1)))
        return _to_regressed_order(IK_STAGES, torch.cat(outs, -1))


class MLPIKSolver(nn.Module):
    """Ablation: one flat MLP instead of the tree, same inputs and outputs, and as wide as
    it takes to have the tree solver's parameter count (hidden 538: 134.5 k parameters
    each), so the comparison is of structure, not size."""

    def __init__(self, hidden: int = 538):
        super().__init__()
        self.net = mlp(_ALL_IN, hidden, 6 * len(REGRESSED_JOINTS))

    def forward(self, h0: Tensor, joints: Tensor, rotations: Tensor) -> Tensor:
        return _to_regressed_order((REGRESSED_JOINTS,), self.net(_ik_inputs(h0, joints, rotations)[1]))


def local_rotations(global15: Tensor) -> Tensor:
    """15 root-frame globals -> local rotations of all 24 joints: pelvis identity (root
    frame), the not-estimated joints identity (they follow their parent)."""
    eye = torch.eye(3, dtype=global15.dtype, device=global15.device).expand(global15.shape[:-3] + (3, 3))
    reg = {j: i for i, j in enumerate(REGRESSED_JOINTS)}
    glob: list[Tensor] = []
    for j in range(NUM_JOINTS):
        glob.append(eye if j == 0 else global15[..., reg[j], :, :] if j in reg else glob[PARENTS[j]])
    local = global_to_local(torch.stack(glob, dim=-3))
    ignored = torch.zeros(NUM_JOINTS, dtype=torch.bool, device=global15.device)
    ignored[list(IGNORED_JOINTS) + [0]] = True
    return torch.where(ignored[:, None, None], torch.eye(3, dtype=local.dtype, device=local.device), local)


class FIP(nn.Module):
    """The whole network. ``ik`` picks the tree solver or the flat-MLP ablation;
    ``use_shape=False`` is the no-shape ablation: the measurements are ignored, a learned
    constant body code stands in for them and the half-body regressors get no body input;
    ``shared_integral=False`` the no-shared-model ablation (one integrator for all five);
    ``shape_fusion`` how the half-body regressors take the body code (see there).
    """

    def __init__(self, ik: str = "tree", use_shape: bool = True, dropout: float = 0.2,
                 shared_integral: bool = True, shape_fusion: str = "concat"):
        super().__init__()
        if ik not in ("tree", "mlp"):
            raise ValueError(f"ik must be 'tree' or 'mlp', not {ik!r}")
        self.config = {"ik": ik, "use_shape": bool(use_shape), "dropout": float(dropout),
                       "shared_integral": bool(shared_integral), "shape_fusion": shape_fusion}
        self.tpose = TPoseRegressor(dropout)
        self.initial_leaf = InitialLeafRegressor(dropout)
        self.integral = SharedIntegralRegressor() if shared_integral else JointIntegralRegressor()
        self.upper = HalfBodyRegressor(len(UPPER_SENSORS), len(UPPER_POSITION_JOINTS), use_shape,
                                       shape_fusion)
        self.lower = HalfBodyRegressor(len(LOWER_SENSORS), len(LOWER_POSITION_JOINTS), use_shape,
                                       shape_fusion)
        self.ik = TreeIKSolver() if ik == "tree" else MLPIKSolver()
        self.mean_body = None if use_shape else nn.Parameter(torch.zeros(6))

    def encode(self, measurements: Tensor, initial_pose: Tensor) -> dict[str, Tensor]:
        """Per-performer context, computed once: body code, skeleton, initial leaves."""
        if self.mean_body is None:
            code = self.tpose.body_code(measurements)
        else:
            code = self.mean_body.expand(measurements.shape[0], 6)
        skeleton = self.tpose(code)
        return {"code": code, "skeleton": skeleton,
                "initial_leaves": self.initial_leaf(skeleton, initial_pose)}

    def frames(self, x: Tensor, ctx: dict[str, Tensor], state=None):
        """``x (B, T, 5, 12)`` -> per-frame outputs and the recurrent state
        ``(integral, upper, lower)`` LSTM ``(h, c)`` pairs, ``None`` to start."""
        s_int, s_up, s_low = state if state is not None else (None, None, None)
        disp, s_int = self.integral(x, s_int)
        leaves = ctx["initial_leaves"][:, None] + disp
        rot = x[..., 3:]
        up, s_up = self.upper(ctx["code"], leaves[:, :, UPPER_SENSORS], rot[:, :, UPPER_SENSORS], s_up)
        low, s_low = self.lower(ctx["code"], leaves[:, :, LOWER_SENSORS], rot[:, :, LOWER_SENSORS], s_low)
        joints = torch.cat((up, low), dim=-2)[..., _TO_POSITION_ORDER, :]
        glob = self.ik(ctx["skeleton"][:, None], joints, rot)
        out = {"leaf_positions": leaves, "joint_positions": joints,
               "global_rotations": glob, "local_rotations": local_rotations(glob)}
        return out, (s_int, s_up, s_low)

    def forward(self, x: Tensor, measurements: Tensor, initial_pose: Tensor) -> dict[str, Tensor]:
        """``x (B, T, 5, 12)``, ``measurements (B, 4)``, ``initial_pose (B, 15, 3, 3)`` ->
        ``skeleton (B, 57)``, ``initial_leaves (B, 5, 3)``, ``leaf_positions (B, T, 5, 3)``,
        ``joint_positions (B, T, 19, 3)``, ``global_rotations (B, T, 15, 3, 3)``,
        ``local_rotations (B, T, 24, 3, 3)``; all in the root frame."""
        ctx = self.encode(measurements, initial_pose)
        out, _ = self.frames(x, ctx)
        return {"skeleton": ctx["skeleton"], "initial_leaves": ctx["initial_leaves"], **out}
