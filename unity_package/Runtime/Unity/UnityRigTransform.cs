// The boundary between Core's double-precision math and Unity's types.
using System;
using System.Collections.Generic;
using UnityEngine;

namespace FipBridge.Unity
{
    public static class FipUnityMath
    {
        public static Quaternion ToUnity(Quat q) { return new Quaternion((float)q.X, (float)q.Y, (float)q.Z, (float)q.W); }
        public static Quat ToCore(Quaternion q) { return new Quat(q.w, q.x, q.y, q.z); }
        public static Vector3 ToUnity(Vec3 v) { return new Vector3((float)v.X, (float)v.Y, (float)v.Z); }
        public static Vec3 ToCore(Vector3 v) { return new Vec3(v.x, v.y, v.z); }
    }

    /// <summary>APIs that changed across Unity versions, in one place.</summary>
    public static class FipUnityCompat
    {
        /// <summary>The first loaded object of type T, or null. Unity 2023.1+ (Unity 6) made
        /// FindObjectOfType obsolete in favour of FindFirstObjectByType.</summary>
        public static T FindFirst<T>() where T : UnityEngine.Object
        {
#if UNITY_2023_1_OR_NEWER
            return UnityEngine.Object.FindFirstObjectByType<T>();
#else
            return UnityEngine.Object.FindObjectOfType<T>();
#endif
        }
    }

    /// <summary>A Transform seen by the Core Retargeter (world rotation and position).</summary>
    public class UnityRigTransform : IRigTransform
    {
        public readonly Transform Transform;

        public UnityRigTransform(Transform t) { Transform = t; }

        public Quat Rotation
        {
            get { return FipUnityMath.ToCore(Transform.rotation); }
            set { Transform.rotation = FipUnityMath.ToUnity(value); }
        }

        public Vec3 Position
        {
            get { return FipUnityMath.ToCore(Transform.position); }
            set { Transform.position = FipUnityMath.ToUnity(value); }
        }
    }

    /// <summary>Puts a Humanoid rig into the T-pose its Avatar stored at import, and back on
    /// Dispose: Unity's Humanoid import requires that pose, so it is the reliable rest pose
    /// whatever pose the model stands in. The stored pose is by transform name, so only the
    /// Animator's human bones (found through its humanoid map) and the transforms above them
    /// are posed: a prop or accessory that shares a bone's name is never moved.</summary>
    public struct AvatarTPose : IDisposable
    {
        readonly List<Transform> _moved;
        readonly List<Quaternion> _rotations;
        readonly List<Vector3> _positions;

        public AvatarTPose(Animator animator)
        {
            _moved = new List<Transform>();
            _rotations = new List<Quaternion>();
            _positions = new List<Vector3>();
            Avatar avatar = animator.avatar;
            if (avatar == null) return;
            SkeletonBone[] skeleton = avatar.humanDescription.skeleton;
            if (skeleton == null || skeleton.Length == 0)
            {
                Debug.LogWarning("FIP Bridge: the Avatar stores no T-pose (reimport it); using the current pose.", animator);
                return;
            }
            var stored = new Dictionary<string, SkeletonBone>();
            foreach (SkeletonBone b in skeleton)
                if (b.name != null && !stored.ContainsKey(b.name)) stored[b.name] = b;
            var posed = new HashSet<Transform>();
            foreach (HumanBodyBones? bone in FipAvatar.BoneMap())
            {
                if (!bone.HasValue) continue;
                for (Transform t = animator.GetBoneTransform(bone.Value); t != null && t != animator.transform; t = t.parent)
                {
                    SkeletonBone b;
                    if (!posed.Add(t) || !stored.TryGetValue(t.name, out b)) continue;
                    _moved.Add(t);
                    _rotations.Add(t.localRotation);
                    _positions.Add(t.localPosition);
                    t.localRotation = b.rotation;
                    t.localPosition = b.position;
                }
            }
        }

        public void Dispose()
        {
            if (_moved == null) return;
            for (int i = 0; i < _moved.Count; i++)
            {
                _moved[i].localRotation = _rotations[i];
                _moved[i].localPosition = _positions[i];
            }
        }
    }
}

namespace FipBridge.Unity
{
    /// <summary>The local rotations and positions of some transforms, to put back what the
    /// avatar moved: each frame before retargeting (children moved for virtual joints, and the
    /// whole rig when no Animator controller writes it), and on OnDisable.</summary>
    public sealed class RigSnapshot
    {
        readonly Transform[] _t;
        readonly Quaternion[] _rot;
        readonly Vector3[] _pos;

        /// <param name="transforms">null entries are skipped</param>
        public RigSnapshot(Transform[] transforms)
        {
            _t = (Transform[])transforms.Clone();
            _rot = new Quaternion[_t.Length];
            _pos = new Vector3[_t.Length];
            Take();
        }

        /// <summary>Remember the transforms' current local pose.</summary>
        public void Take()
        {
            for (int i = 0; i < _t.Length; i++)
            {
                if (_t[i] == null) continue;
                _rot[i] = _t[i].localRotation;
                _pos[i] = _t[i].localPosition;
            }
        }

        /// <summary>Put back local rotations where rotations[i] and local positions where
        /// positions[i] (a null mask: all).</summary>
        public void Restore(bool[] rotations, bool[] positions)
        {
            for (int i = 0; i < _t.Length; i++)
            {
                if (_t[i] == null) continue;
                if (rotations == null || rotations[i]) _t[i].localRotation = _rot[i];
                if (positions == null || positions[i]) _t[i].localPosition = _pos[i];
            }
        }
    }
}
