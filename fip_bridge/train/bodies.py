"""Build the body-shape table ``fip_bridge/body/data/bodies.npz`` from the anny body model.

    python -m fip_bridge.train.bodies --n 2000 --seed 0 --out fip_bridge/body/data/bodies.npz

Training-time tool (needs ``anny``); the runtime reads the table with
``fip_bridge.body.shapes``. Every body is stored in the model frame (Y up, +X left, +Z
forward), in a T-pose, feet on y = 0, pelvis at x = z = 0.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from fip_bridge.body.frames import ANNY_TO_MODEL
from fip_bridge.body.joints import JOINT_NAMES, NUM_JOINTS
from fip_bridge.body.rotations import rotation_between

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "body" / "data" / "bodies.npz"

# Head of each anny bone (default 104-bone rig) that carries an SMPL-24 joint, in SMPL order.
SMPL_FROM_ANNY: tuple[str, ...] = (
    "root", "upperleg01.L", "upperleg01.R", "spine04", "lowerleg01.L", "lowerleg01.R",
    "spine03", "foot.L", "foot.R", "spine01", "toe3-1.L", "toe3-1.R", "neck01",
    "clavicle.L", "clavicle.R", "head", "upperarm01.L", "upperarm01.R", "lowerarm01.L",
    "lowerarm01.R", "wrist.L", "wrist.R", "finger3-1.L", "finger3-1.R",
)
ARMPIT_VERTEX = 8289  # left armpit crease, default anny topology
MESH_VERTICES = 500
MESH_PCA_MAX_ERROR = 5e-4  # metres: smallest PCA rank whose worst vertex error is below this

# Sampling: adults 20-50 years; anny's WHO-calibrated height/weight/muscle distributions.
AGE_YEARS = (20.0, 50.0)
GENDER_JITTER = 0.15  # male gender in [0, 0.15], female in [0.85, 1]: mild androgyny
HEIGHT_RANGE = {0: (1.58, 2.00), 1: (1.50, 1.88)}  # metres, per sex
BMI_RANGE = (17.0, 36.0)  # anny's own volume-based mass (980 kg/m^3)
LEG_RATIO_RANGE = (0.44, 0.54)  # leg length / height


def _load_anny():
    import warnings

    import anny
    from anny.anthropometry import Anthropometry
    from anny.shape_distribution import SimpleShapeDistribution

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = anny.Anny()  # rig "anny" (104 bones), default topology
    return model, SimpleShapeDistribution(model), Anthropometry(model)


def _sample_phenotypes(dist, model, sex: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Phenotype rows (in ``model.phenotype_labels`` order) and ages in years, for given sexes."""
    n, dt = len(sex), model.dtype
    years = torch.empty(n, dtype=dt).uniform_(*AGE_YEARS)
    age = dist.morphological_age_mapping.morphological_to_anny_age(years)
    female = sex.bool()
    gender = torch.rand(n, dtype=dt) * GENDER_JITTER
    gender = torch.where(female, 1.0 - gender, gender)
    values = {"gender": gender, "age": age}
    for name in ("height", "weight", "muscle", "proportions"):
        boys = getattr(dist, f"boys_conditional_{name}_distribution")
        girls = getattr(dist, f"girls_conditional_{name}_distribution")
        values[name] = torch.where(female, girls.get_torch_distribution(age).sample(),
                                   boys.get_torch_distribution(age).sample())
    return torch.stack([values[k] for k in model.phenotype_labels], dim=1), years


def _driver_table(model) -> list[int]:
    """Per anny bone, the nearest ancestor-or-self that the T-pose re-orients (or -1)."""
    drivers = {model.bone_labels.index(b) for s in "LR" for b in
               (f"upperarm01.{s}", f"lowerarm01.{s}", f"upperleg01.{s}", f"lowerleg01.{s}",
                f"foot.{s}")}
    out = []
    for b in range(len(model.bone_labels)):
        a = b
        while a >= 0 and a not in drivers:
            a = model.bone_parents[a]
        out.append(a)
    return out


def _tpose_orientations(model, heads: torch.Tensor, drivers: list[int]) -> torch.Tensor:
    """World-frame rotations (B, bones, 3, 3) taking anny's A-pose rest to our T-pose.

    We pose with anny's own skinning rather than rotating joints by hand, so the mesh, the
    armpit vertex and the head-top vertex follow the arms consistently. Each upper arm turns
    about its shoulder so the elbow lies along +-X, then the forearm straightens the elbow
    (anny's rest has it bent ~50 deg, forearm forward); the hand stays rigid with the forearm.
    The legs are made vertical the same way (anny's feet stand ~9 cm wider than the hips;
    SMPL's rest legs hang nearly straight) while the feet keep their rest orientation, flat.
    """
    idx = model.bone_labels.index
    bsz, nb = heads.shape[:2]
    eye = torch.eye(3, dtype=heads.dtype).expand(bsz, 3, 3)
    rots = {}
    for s, sign in (("L", 1.0), ("R", -1.0)):
        for top, mid, end, target in (
            ("upperarm01", "lowerarm01", "wrist", (sign, 0.0, 0.0)),
            ("upperleg01", "lowerleg01", "foot", (0.0, 0.0, -1.0)),
        ):
            a, b, c = (idx(f"{n}.{s}") for n in (top, mid, end))
            t = heads.new_tensor(target).expand(bsz, 3)
            r1 = rotation_between(heads[:, b] - heads[:, a], t)
            u2 = (r1 @ (heads[:, c] - heads[:, b])[..., None])[..., 0]
            rots[a], rots[b] = r1, rotation_between(u2, t) @ r1
        rots[idx(f"foot.{s}")] = eye
    out = eye[:, None].expand(bsz, nb, 3, 3).clone()
    for b, d in enumerate(drivers):
        if d >= 0:
            out[:, b] = rots[d]
    return out


def _smpl_joint_of_bone(model) -> list[int]:
    """Collapse anny's bones onto SMPL joints: fingers -> hand, toes -> foot, otherwise the
    nearest ancestor-or-self bone that carries an SMPL joint (twist and intermediate bones
    move rigidly with it in a T-pose-relative SMPL pose)."""
    carrier = {model.bone_labels.index(b): j for j, b in enumerate(SMPL_FROM_ANNY)}
    out = []
    for b, name in enumerate(model.bone_labels):
        side = name[-1]
        if name.startswith(("finger", "metacarpal")):
            out.append(JOINT_NAMES.index(f"{side}_hand"))
            continue
        if name.startswith("toe"):
            out.append(JOINT_NAMES.index(f"{side}_foot"))
            continue
        a = b
        while a not in carrier:
            a = model.bone_parents[a]
        out.append(carrier[a])
    return out


@torch.no_grad()
def _tpose_batch(model, anth, pheno: torch.Tensor, drivers: list[int]) -> dict[str, torch.Tensor]:
    """T-pose joints, vertices and measurements for a batch of phenotypes (model frame)."""
    z = pheno.new_zeros(len(pheno), 0)
    coeffs = model._get_phenotype_blendshape_coefficients(pheno, z, z)
    rest = model.get_rest_model(coeffs)
    heads, poses = rest["rest_bone_heads"], rest["rest_bone_poses"]
    delta = poses.clone()  # 'world-orient': each bone's world orientation, heads follow
    delta[..., :3, :3] = _tpose_orientations(model, heads, drivers) @ poses[..., :3, :3]
    transforms, posed = model.get_bone_transforms(delta, poses, pose_parameterization="world-orient")
    verts = model.get_skinned_vertices(rest["rest_vertices"], transforms)
    bone_index = [model.bone_labels.index(b) for b in SMPL_FROM_ANNY]
    basis = ANNY_TO_MODEL.to(verts)
    joints = posed[:, bone_index, :3, 3] @ basis.T
    verts = verts @ basis.T
    shift = torch.zeros_like(joints[:, :1])
    shift[..., 0], shift[..., 2] = joints[:, :1, 0], joints[:, :1, 2]
    shift[..., 1] = verts[..., 1].min(dim=1, keepdim=True).values
    joints, verts = joints - shift, verts - shift
    height = verts[..., 1].max(dim=1).values
    arm = (joints[:, 20] - verts[:, ARMPIT_VERTEX]).norm(dim=-1)
    leg = sum((joints[:, a] - joints[:, b]).norm(dim=-1) for a, b in ((1, 4), (4, 7), (2, 5), (5, 8))) / 2
    mass = anth.mass(rest["rest_vertices"])
    return dict(joints=joints, verts=verts, height=height, arm=arm, leg=leg, mass=mass,
                bmi=mass / height ** 2)


def _plausible(sex: torch.Tensor, out: dict[str, torch.Tensor]) -> torch.Tensor:
    h = out["height"]
    lo = torch.where(sex.bool(), HEIGHT_RANGE[1][0], HEIGHT_RANGE[0][0])
    hi = torch.where(sex.bool(), HEIGHT_RANGE[1][1], HEIGHT_RANGE[0][1])
    ratio = out["leg"] / h
    return ((h >= lo) & (h <= hi) & (out["bmi"] >= BMI_RANGE[0]) & (out["bmi"] <= BMI_RANGE[1])
            & (ratio >= LEG_RATIO_RANGE[0]) & (ratio <= LEG_RATIO_RANGE[1]))


def _mesh_subset(model, verts: torch.Tensor, k: int) -> np.ndarray:
    """Farthest-point sample of ``k`` surface vertices on one T-posed body (deterministic).

    Eye vertices and anny's internal cavities (mouth interior) are left out: the Mesh metric
    is about the skin."""
    from anny.paths import get_anny_root_dir

    cav = torch.load(get_anny_root_dir() / "data" / "template_mesh_internal_cavities.pth",
                     weights_only=False)["vertex_indices"]
    base = model.base_mesh_vertex_indices.cpu().numpy()
    ok = ~np.isin(base, np.asarray(cav))
    eyes = [model.bone_labels.index(b) for b in ("eye.L", "eye.R")]
    w, i = model.vertex_bone_weights.cpu().numpy(), model.vertex_bone_indices.cpu().numpy()
    ok &= (w * np.isin(i, eyes)).sum(1) < 0.5
    cand = np.flatnonzero(ok)
    p = verts[cand].cpu().numpy().astype(np.float64)
    chosen = [int(np.argmax(p[:, 1]))]  # start at the head top
    dist = np.linalg.norm(p - p[chosen[0]], axis=1)
    for _ in range(k - 1):
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(p - p[nxt], axis=1))
    return np.sort(cand[chosen])


def _collapsed_weights(model, subset: np.ndarray) -> np.ndarray:
    """(V, 24) skinning weights of the subset on the SMPL joints (anny's weights are shared
    by all phenotypes, so one table serves every body)."""
    w = model.vertex_bone_weights[subset].cpu().numpy()
    i = model.vertex_bone_indices[subset].cpu().numpy()
    joint = np.asarray(_smpl_joint_of_bone(model))
    out = np.zeros((len(subset), NUM_JOINTS))
    np.add.at(out, (np.arange(len(subset))[:, None].repeat(w.shape[1], 1), joint[i]), w)
    return out / out.sum(1, keepdims=True)


def _pca(x: np.ndarray, max_error: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Smallest-rank PCA of (N, D) whose worst reconstructed coordinate error < max_error."""
    mean = x.mean(0)
    u, s, vt = np.linalg.svd(x - mean, full_matrices=False)
    for k in range(1, len(s) + 1):
        coeffs = (x - mean) @ vt[:k].T
        err = np.abs(coeffs @ vt[:k] + mean - x).max()
        if err < max_error:
            break
    return mean, vt[:k], coeffs, float(err)


def build_bodies(n: int = 2000, seed: int = 0, out: str | Path = DEFAULT_OUT,
                 progress: bool = True, batch: int = 200) -> dict[str, np.ndarray]:
    """Sample ``n`` plausible adult bodies (half each sex), T-pose them, save the table."""
    t0 = time.time()
    model, dist, anth = _load_anny()
    drivers = _driver_table(model)
    # Mesh metric support: a fixed vertex subset, chosen on a mid-range adult (all
    # phenotypes 0.5, age 35), the same indices for every body.
    mid = torch.full((1, len(model.phenotype_labels)), 0.5, dtype=model.dtype)
    mid[0, model.phenotype_labels.index("age")] = \
        dist.morphological_age_mapping.morphological_to_anny_age(mid.new_tensor([35.0]))[0]
    subset = _mesh_subset(model, _tpose_batch(model, anth, mid, drivers)["verts"][0], MESH_VERTICES)
    counts = {0: n // 2, 1: n - n // 2}
    rows = {0: [], 1: []}
    tried = plausible = 0
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n, desc="bodies", unit="body")
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        while any(len(rows[s]) < counts[s] for s in rows):
            sex = torch.tensor([s for s in rows for _ in range(batch // 2)])
            pheno, years = _sample_phenotypes(dist, model, sex)
            res = _tpose_batch(model, anth, pheno, drivers)
            keep = _plausible(sex, res)
            tried += len(sex)
            plausible += int(keep.sum())
            for i in torch.nonzero(keep)[:, 0].tolist():
                s = int(sex[i])
                if len(rows[s]) < counts[s]:
                    rows[s].append(dict(sex=s, pheno=pheno[i], years=years[i], bmi=res["bmi"][i],
                                        verts=res["verts"][i, subset],
                                        **{k: res[k][i] for k in ("joints", "height", "arm", "leg", "mass")}))
                    if bar is not None:
                        bar.update(1)
    if bar is not None:
        bar.close()
    # alternate the sexes, so any prefix of the table is balanced
    order = [r for pair in zip(rows[0], rows[1]) for r in pair] + rows[1][len(rows[0]):]
    col = lambda k: torch.stack([torch.as_tensor(r[k]) for r in order]).double().numpy()
    sex = np.array([r["sex"] for r in order], dtype=np.int8)
    # The subset's T-pose positions are smooth in the phenotype: a PCA stores them in about a
    # tenth of the space of float16 positions (0.6 MB instead of 6 MB for 2,000 bodies).
    mean, basis, coeffs, pca_err = _pca(col("verts").reshape(len(order), -1), MESH_PCA_MAX_ERROR)

    table = dict(
        sex=sex,
        measurements=np.stack([sex, col("height"), col("arm"), col("leg")], 1).astype(np.float32),
        rest_joints=col("joints").astype(np.float32),
        phenotypes=col("pheno").astype(np.float32),
        phenotype_labels=np.array(model.phenotype_labels),
        age_years=col("years").astype(np.float32),
        mass=col("mass").astype(np.float32),
        bmi=col("bmi").astype(np.float32),
        mesh_vertex_ids=subset.astype(np.int32),
        mesh_weights=_collapsed_weights(model, subset).astype(np.float32),
        mesh_mean=mean.reshape(-1, 3).astype(np.float32),
        mesh_basis=basis.reshape(len(basis), -1, 3).astype(np.float32),
        mesh_coeffs=coeffs.astype(np.float32),
        info=np.array(f"anny {__import__('anny').__version__}; seed {seed}; "
                      f"{plausible} of {tried} sampled plausible; "
                      f"mesh PCA rank {len(basis)}, max error {pca_err * 1000:.2f} mm"),
    )
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **table)
    _summary(table, plausible, tried, pca_err, time.time() - t0, out)
    return table


def fit_calibration(joints: np.ndarray, meas: np.ndarray) -> dict[str, tuple[float, ...]]:
    """Least-squares fit of the constants of ``shapes.measurements_from_joints``."""
    j = joints.astype(np.float64)
    height, arm, leg = meas[:, 1], meas[:, 2], meas[:, 3]
    one = np.ones_like(leg)
    ankle = np.minimum(j[:, 7, 1], j[:, 8, 1])  # the floor is y = 0
    ankle_fit = np.linalg.lstsq(np.stack([one, leg], 1), ankle, rcond=None)[0]
    head = j[:, 15, 1] - (ankle - np.stack([one, leg], 1) @ ankle_fit)
    top_fit = np.linalg.lstsq(np.stack([one, head], 1), height - j[:, 15, 1], rcond=None)[0]
    n = lambda a, b: np.linalg.norm(j[:, a] - j[:, b], axis=-1)
    chain = (n(16, 18) + n(18, 20) + n(17, 19) + n(19, 21)) / 2
    return dict(ankle_height=tuple(ankle_fit), head_top=tuple(top_fit),
                arm_ratio=(float(chain @ arm / (chain @ chain)),))


def _summary(t: dict[str, np.ndarray], plausible: int, tried: int, pca_err: float,
             seconds: float, out: Path) -> None:
    from fip_bridge.body import shapes

    m, sex = t["measurements"], t["sex"]
    print(f"{len(sex)} bodies ({(sex == 0).sum()} male, {(sex == 1).sum()} female); "
          f"{plausible} of {tried} sampled were plausible; {seconds:.1f} s -> {out} "
          f"({out.stat().st_size / 1e6:.2f} MB)")
    pct = (1, 5, 50, 95, 99)
    for name, col in (("height", 1), ("arm", 2), ("leg", 3)):
        for s, label in ((0, "M"), (1, "F")):
            p = np.percentile(m[sex == s, col], pct)
            print(f"  {name:6s} {label} p{pct}: " + " ".join(f"{v:.3f}" for v in p))
    for s, label in ((0, "M"), (1, "F")):
        p = np.percentile(t["bmi"][sex == s], pct)
        print(f"  bmi    {label} p{pct}: " + " ".join(f"{v:.1f}" for v in p))
    print(f"  mesh: {len(t['mesh_vertex_ids'])} vertices, PCA rank {len(t['mesh_basis'])}, "
          f"max error {pca_err * 1000:.2f} mm")
    fit = fit_calibration(t["rest_joints"], m)
    print("  calibration fit: " + "; ".join(f"{k} " + ", ".join(f"{v:.4f}" for v in vals)
                                            for k, vals in fit.items()))
    est = shapes.measurements_from_joints(torch.from_numpy(t["rest_joints"]), torch.from_numpy(m[:, 0]))
    err = (est - torch.from_numpy(m)).abs()
    for i, name in enumerate(shapes.MEASUREMENT_NAMES[1:], 1):
        print(f"  measurements_from_joints {name}: mean {err[:, i].mean() * 1000:.1f} mm, "
              f"p95 {err[:, i].quantile(0.95) * 1000:.1f} mm, max {err[:, i].max() * 1000:.1f} mm")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="number of bodies")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    build_bodies(args.n, args.seed, args.out, progress=not args.no_progress)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
