// Retargeting SMPL-24 local rotations onto any humanoid rig, the way Rokoko and Xsens do:
// with the avatar in T-pose, remember each bone's world rotation relative to the avatar
// root (rest[j]); each frame compose the received local rotations down the SMPL tree to
// world rotations W[j] (identity in T-pose, so the rest pose reproduces itself) and set
//     bone.rotation = avatarRoot.rotation * W[j] * rest[j].
// Plain C# over IRigTransform, so it runs in Unity (Transform adapter) and in unit tests
// (stub transforms) alike. Rotations are in Unity's convention.
//
// Rigs without optional bones (no UpperChest, Chest, Neck or Shoulder): the rotations of the
// present bones stay right, but a child of a missing joint would hang off its rig parent
// unbent (4.9 cm off at the head when the spine bends). A single rotation of the ancestor
// cannot fix that (a bent chain is shorter than a straight one), so the missing joint is
// kept as a virtual joint: its rest position is placed along the rig's ancestor -> child
// vector in the proportions of the performer's skeleton, and each frame the child is put
// where the chain through the virtual joint, rotated by the server's pose, ends.
using System;

namespace FipBridge
{
    /// <summary>The part of a transform retargeting needs, in world space.</summary>
    public interface IRigTransform
    {
        Quat Rotation { get; set; }
        Vec3 Position { get; set; }
    }

    /// <summary>Where the performer's translation goes.</summary>
    public enum RootMotionTarget
    {
        /// <summary>The hips move within the avatar; its root stays (the default).</summary>
        Hips,
        /// <summary>The horizontal part is handed back as RootDelta, for the caller to move the
        /// avatar's root (its transform, a CharacterController); the hips keep only the height.</summary>
        Root,
    }

    public class RetargetOptions
    {
        /// <summary>With RootMotion: move the hips, or hand the horizontal motion back (RootDelta).</summary>
        public RootMotionTarget RootMotionTo = RootMotionTarget.Hips;
        /// <summary>Swap left and right and reflect, for a mirror-image avatar (webcam style).</summary>
        public bool Mirror;
        /// <summary>Move the hips with the performer's root position (when the server sends it).</summary>
        public bool RootMotion = true;
        /// <summary>Metres -> avatar units; 0 = automatic from the leg lengths.</summary>
        public double RootScale;
        /// <summary>Exponential smoothing time constant in seconds (0 = none).</summary>
        public double SmoothingSeconds;
        /// <summary>Per SMPL joint: false leaves that bone to the Animator. Null = all on.</summary>
        public bool[] Mask;
        /// <summary>Place the children of missing optional bones (virtual joints, see above).</summary>
        public bool PlaceChildrenOfMissingBones = true;
    }

    public class Retargeter
    {
        public const int N = Protocol.NumJoints;
        readonly IRigTransform _root;
        readonly IRigTransform[] _bones;
        readonly Quat[] _rest = new Quat[N];
        readonly Quat[] _world = new Quat[N];
        readonly Quat[] _mirrored = new Quat[N];
        readonly Quat[] _smoothed = new Quat[N];
        readonly Vec3[] _restPos = new Vec3[N];      // rest positions in the root's frame (virtual ones for missing joints)
        readonly int[] _ancestor = new int[N];       // nearest present ancestor, -1 if none
        readonly bool[] _placed = new bool[N];       // present, with a missing SMPL parent
        readonly Vec3[] _posed = new Vec3[N];        // this frame's world positions along virtual chains
        Vec3[] _virtualFrom;                          // the offsets the virtual joints were made from
        bool _virtualReady;
        bool _hasSmoothed;
        Vec3 _smoothedRoot;
        double _avatarHips;
        Vec3 _lastHorizontal;
        bool _hasLastHorizontal;

        /// <summary>A larger horizontal step in one frame is a reset (a server restart, a yaw
        /// reset), not motion: the root is not moved for it.</summary>
        public const double MaxRootStepMetres = 0.5;

        /// <summary>With RootMotionTarget.Root: the world translation of the last Apply, for the
        /// caller to add to the avatar's root (zero on the first frame and after a reset).</summary>
        public Vec3 RootDelta { get; private set; }

        /// <summary>The next Apply starts root motion afresh (no delta): after a gap in the stream.</summary>
        public void ResetRootMotion() { _hasLastHorizontal = false; RootDelta = Vec3.Zero; }

        /// <param name="root">the avatar's root (the Animator's transform)</param>
        /// <param name="bones">24 bones in SMPL order; null where the rig has no such bone</param>
        public Retargeter(IRigTransform root, IRigTransform[] bones)
        {
            if (root == null) throw new ArgumentNullException("root");
            if (bones == null || bones.Length != N) throw new ArgumentException("bones needs 24 entries (null where missing)");
            _root = root;
            _bones = (IRigTransform[])bones.Clone();
            for (int j = 0; j < N; j++)
            {
                int a = Protocol.Parents[j];
                while (a >= 0 && _bones[a] == null) a = Protocol.Parents[a];
                _ancestor[j] = a;
                int p = Protocol.Parents[j];
                _placed[j] = _bones[j] != null && p >= 0 && _bones[p] == null && a >= 0;
            }
        }

        /// <summary>How many of the 22 Humanoid joints have a bone.</summary>
        public int BoneCount
        {
            get { int n = 0; foreach (var b in _bones) if (b != null) n++; return n; }
        }

        /// <summary>Joints whose bone is missing but whose children are placed through a
        /// virtual joint (the optional Humanoid bones the rig lacks).</summary>
        public bool IsVirtual(int joint) { return _bones[joint] == null && HasPlacedDescendant(joint); }

        bool HasPlacedDescendant(int joint)
        {
            for (int k = joint + 1; k < N; k++)
                if (_placed[k] && IsAncestor(joint, k)) return true;
            return false;
        }

        static bool IsAncestor(int a, int k)
        {
            for (int p = Protocol.Parents[k]; p >= 0; p = Protocol.Parents[p]) if (p == a) return true;
            return false;
        }

        /// <summary>A one-line warning about the bones found, or null when the rig is usable:
        /// none found (Optimize Game Objects strips them), or required Humanoid bones absent.</summary>
        public static string RigWarning(bool[] present)
        {
            int found = 0;
            for (int j = 0; j < present.Length; j++) if (present[j]) found++;
            if (found == 0)
                return "no bones found: the model exposes no bone transforms (untick Rig > Optimize Game Objects in its import settings, or expose the bones)";
            var missing = new System.Text.StringBuilder();
            foreach (int j in RequiredJoints)
                if (!present[j]) missing.Append(missing.Length > 0 ? ", " : "").Append(Protocol.HumanoidBones[j]);
            return missing.Length > 0 ? "required Humanoid bones not found: " + missing + " (are they exposed?)" : null;
        }

        /// <summary>The joints Unity's Humanoid requires (all but Chest, UpperChest, Neck,
        /// Shoulders, Toes and the hand ends).</summary>
        public static readonly int[] RequiredJoints = { 0, 1, 2, 3, 4, 5, 7, 8, 15, 16, 17, 18, 19, 20, 21 };

        public bool HasRest { get; private set; }
        /// <summary>Hips above the avatar's root (its feet) in T-pose, world units: the
        /// automatic root scale's numerator.</summary>
        public double AvatarHipsHeight { get { return _avatarHips; } }

        public bool HasBone(int joint) { return _bones[joint] != null; }

        /// <summary>The rig's bone of a joint (null where missing), and the avatar root.</summary>
        public IRigTransform Bone(int joint) { return _bones[joint]; }
        public IRigTransform Root { get { return _root; } }

        /// <summary>Whether Apply writes this joint's bone rotation under these options.</summary>
        public bool Writes(int joint, RetargetOptions o)
        {
            return _bones[joint] != null && (o.Mask == null || joint >= o.Mask.Length || o.Mask[joint]);
        }

        /// <summary>Whether Apply writes this joint's bone position: the hips with root motion,
        /// the children of missing bones when placed.</summary>
        public bool WritesPosition(int joint, RetargetOptions o, bool hasRoot)
        {
            if (!Writes(joint, o)) return false;
            return joint == 0 ? o.RootMotion && hasRoot : o.PlaceChildrenOfMissingBones && _placed[joint];
        }

        /// <summary>Record the rest pose; the avatar must stand in T-pose, facing its root's forward.</summary>
        public void CaptureRest()
        {
            Quat inv = _root.Rotation.Normalized().Conjugate();
            for (int j = 0; j < N; j++)
                _rest[j] = _bones[j] == null ? Quat.Identity : (inv * _bones[j].Rotation).Normalized();
            _avatarHips = _bones[0] == null ? 0 : (inv * (_bones[0].Position - _root.Position)).Y;
            for (int j = 0; j < N; j++)
                if (_bones[j] != null) _restPos[j] = inv * (_bones[j].Position - _root.Position);
            _virtualReady = false;
            _hasSmoothed = false;
            HasRest = true;
        }

        /// <summary>Rest positions of the missing joints (root frame): each chain from a present
        /// ancestor A to a present descendant D through missing joints follows the performer's
        /// offsets (Unity convention), scaled to the rig's |A -> D|; without offsets the
        /// virtual joints sit at A. The last segment ends exactly at D's rest position, so the
        /// rest pose reproduces itself.</summary>
        void MakeVirtualJoints(Vec3[] offsets)
        {
            bool useOffsets = offsets != null && offsets.Length == N;
            for (int j = 0; j < N; j++)
            {
                if (_bones[j] != null) continue;
                int a = _ancestor[j];
                if (a < 0) { _restPos[j] = Vec3.Zero; continue; }
                int p = Protocol.Parents[j];
                double scale = 0;
                int d = PlacedDescendantThrough(j);
                if (useOffsets && d >= 0)
                {
                    Vec3 chain = Vec3.Zero;
                    for (int k = d; k != a; k = Protocol.Parents[k]) chain = chain + offsets[k];
                    double len = chain.Length;
                    if (len > 1e-6) scale = (_restPos[d] - _restPos[a]).Length / len;
                }
                _restPos[j] = _restPos[p] + (useOffsets ? offsets[j] * scale : Vec3.Zero);
            }
            _virtualFrom = offsets;
            _virtualReady = true;
        }

        /// <summary>The first present descendant of a missing joint whose path up to the joint's
        /// present ancestor has only missing joints; -1 if none.</summary>
        int PlacedDescendantThrough(int joint)
        {
            for (int k = joint + 1; k < N; k++)
                if (_placed[k] && _ancestor[k] == _ancestor[joint] && (IsAncestor(joint, k))) return k;
            return -1;
        }

        /// <summary>The captured rest rotation of a joint's bone relative to the root.</summary>
        public Quat Rest(int joint) { return _rest[joint]; }

        /// <summary>Compose local rotations down the SMPL tree: world[j] = world[parent] * local[j].</summary>
        public static void LocalToWorld(Quat[] local, Quat[] world)
        {
            for (int j = 0; j < N; j++)
            {
                int p = Protocol.Parents[j];
                world[j] = p < 0 ? local[j] : (world[p] * local[j]).Normalized();
            }
        }

        /// <summary>Mirror a world pose: take the opposite side's rotation, reflected in x.</summary>
        public static void Mirror(Quat[] world, Quat[] mirrored)
        {
            for (int j = 0; j < N; j++) mirrored[j] = world[Protocol.MirrorJoint[j]].MirrorX();
        }

        /// <summary>The performer's pelvis height in T-pose (metres): row 0 of the rest
        /// offsets is the pelvis's rest position. 0 when unknown.</summary>
        public static double PerformerHipsHeight(Vec3[] restOffsets)
        {
            if (restOffsets == null || restOffsets.Length != N) return 0;
            return restOffsets[0].Y;
        }

        /// <summary>Metres -> avatar units: the avatar's hips height over the performer's
        /// (so feet stay on the floor), 1 when either is unknown.</summary>
        public double RootScale(RetargetOptions o, double performerHips)
        {
            if (o.RootScale > 0) return o.RootScale;
            return _avatarHips > 1e-6 && performerHips > 1e-6 ? _avatarHips / performerHips : 1.0;
        }

        /// <summary>Pose the rig. local: 24 SMPL local rotations (Unity convention); root: the
        /// pelvis position in metres when hasRoot; dt: seconds since the last call (smoothing);
        /// restOffsets: the performer's 24 rest offsets, Unity convention (FipSession.RestOffsets;
        /// null if unknown): the root scale and the virtual joints of missing bones use them.</summary>
        public void Apply(Quat[] local, bool hasRoot, Vec3 root, RetargetOptions o, double dt, Vec3[] restOffsets)
        {
            if (!HasRest) CaptureRest();
            if (!_virtualReady || !ReferenceEquals(_virtualFrom, restOffsets)) MakeVirtualJoints(restOffsets);
            Apply(local, hasRoot, root, o, dt, PerformerHipsHeight(restOffsets));
        }

        /// <summary>As above with only the performer's hips height (PerformerHipsHeight; 0 if
        /// unknown); virtual joints then follow the offsets last given (none: at their ancestor).</summary>
        public void Apply(Quat[] local, bool hasRoot, Vec3 root, RetargetOptions o, double dt, double performerHips)
        {
            if (!HasRest) CaptureRest();
            if (!_virtualReady) MakeVirtualJoints(null);
            LocalToWorld(local, _world);
            if (o.Mirror)
            {
                Mirror(_world, _mirrored);
                Array.Copy(_mirrored, _world, N);
                root = root.ModelToUnity();   // the same reflection in x as the rotations
            }

            double a = _hasSmoothed ? FipMath.SmoothingWeight(o.SmoothingSeconds, dt) : 1.0;
            for (int j = 0; j < N; j++) _smoothed[j] = a >= 1.0 ? _world[j] : Quat.Slerp(_smoothed[j], _world[j], a);
            if (hasRoot) _smoothedRoot = a >= 1.0 || !_hasSmoothed ? root : Vec3.Lerp(_smoothedRoot, root, a);
            _hasSmoothed = true;

            Quat rootRot = _root.Rotation.Normalized();
            for (int j = 0; j < N; j++)   // parents come before children in SMPL order
            {
                if (_bones[j] == null || (o.Mask != null && j < o.Mask.Length && !o.Mask[j])) continue;
                _bones[j].Rotation = (rootRot * _smoothed[j] * _rest[j]).Normalized();
            }

            RootDelta = Vec3.Zero;
            if (o.RootMotion && hasRoot && _bones[0] != null && (o.Mask == null || o.Mask.Length == 0 || o.Mask[0]))
            {
                Vec3 hips = _smoothedRoot * RootScale(o, performerHips);
                if (o.RootMotionTo == RootMotionTarget.Root)
                {
                    var horizontal = new Vec3(hips.X, 0, hips.Z);
                    Vec3 step = _hasLastHorizontal ? horizontal - _lastHorizontal : Vec3.Zero;
                    if (step.Length <= MaxRootStepMetres * RootScale(o, performerHips)) RootDelta = rootRot * step;
                    _lastHorizontal = horizontal;
                    _hasLastHorizontal = true;
                    hips = new Vec3(0, hips.Y, 0);   // above the root, which the caller moves
                }
                _bones[0].Position = _root.Position + rootRot * hips;
            }

            if (o.PlaceChildrenOfMissingBones) PlaceChildrenOfMissing(rootRot, o.Mask);
        }

        /// <summary>Children of missing joints go where the chain through the virtual joints
        /// ends: from the present ancestor's actual position, each segment's rest vector turned
        /// by its parent's world rotation.</summary>
        void PlaceChildrenOfMissing(Quat rootRot, bool[] mask)
        {
            for (int j = 1; j < N; j++)   // parents first, so placed ancestors are placed already
            {
                int p = Protocol.Parents[j];
                if (_ancestor[j] < 0) continue;
                if (_bones[j] == null)
                {
                    Vec3 from = _bones[p] != null ? _bones[p].Position : _posed[p];
                    _posed[j] = from + rootRot * (_smoothed[p] * (_restPos[j] - _restPos[p]));
                    continue;
                }
                if (!_placed[j] || (mask != null && j < mask.Length && !mask[j])) continue;
                _bones[j].Position = _posed[p] + rootRot * (_smoothed[p] * (_restPos[j] - _restPos[p]));
            }
        }

        /// <summary>The world rotation Apply gives a bone, without smoothing (for checks).</summary>
        public Quat Target(int joint, Quat[] local)
        {
            var world = new Quat[N];
            LocalToWorld(local, world);
            return (_root.Rotation.Normalized() * world[joint] * _rest[joint]).Normalized();
        }
    }
}
