// Drives a Humanoid avatar from one performer. Maps the 24 SMPL joints to HumanBodyBones,
// captures the avatar's rest rotations in T-pose once, then every LateUpdate (after the
// Animator) samples the performer's interpolated pose and applies rest-corrected world
// rotations through the Core Retargeter: bone.rotation = avatarRoot * worldSMPL * rest.
// One component per performer; several avatars may follow the same one.
// Execution order: LateUpdate at ExecutionOrder (-1000), i.e. after the Animator and before
// scripts at the default order 0 and VRM's own LateUpdate work (VRM 0.x VRMSpringBone at the
// default order; VRM 1.0 Vrm10Instance at 11000, its FastSpringBoneService at 11010), so
// spring bones, constraints and IK see this frame's pose, never last frame's.
// The per-frame work is Core's AvatarDriver (stale fallback and blending, tested without
// Unity); this component finds the bones and puts back what it moved (RigSnapshot): each
// frame before driving (so the blend-back target is the Animator's pose, or with no
// controller the pose the avatar had), and on OnDisable.
using System;
using UnityEngine;

namespace FipBridge.Unity
{
    public enum RestPoseSource
    {
        /// <summary>The T-pose stored in the Humanoid Avatar at import (works whatever pose the model stands in).</summary>
        AvatarTPose,
        /// <summary>The pose the model is in when captured (put it in a T-pose yourself).</summary>
        CurrentPose,
    }

    /// <summary>Where FipAvatar puts the performer's translation (with Root Motion on).</summary>
    public enum FipRootMotionTarget
    {
        /// <summary>The hips move; the avatar's transform stays.</summary>
        Hips,
        /// <summary>The avatar's transform moves horizontally (the hips keep the height).</summary>
        Transform,
        /// <summary>A CharacterController is moved (collisions, slopes); the hips keep the height.</summary>
        CharacterController,
    }

    [AddComponentMenu("FIP Bridge/FIP Avatar")]
    [RequireComponent(typeof(Animator))]
    [DefaultExecutionOrder(ExecutionOrder)]
    public class FipAvatar : MonoBehaviour
    {
        public const int ExecutionOrder = -1000;

        [Tooltip("Leave empty to use the scene's first FipConnection.")]
        public FipConnection connection;
        [Tooltip("The performer this avatar follows (0 for the first).")]
        public int performerId = 0;
        [Tooltip("Where the rest (T-pose) rotations come from.")]
        public RestPoseSource restPose = RestPoseSource.AvatarTPose;
        [Tooltip("Move the hips with the performer (when the server estimates translation).")]
        public bool rootMotion = true;
        [Tooltip("Where the performer's walking goes: the hips, this transform, or a CharacterController (Move, with collisions).")]
        public FipRootMotionTarget rootMotionTarget = FipRootMotionTarget.Hips;
        [Tooltip("For Character Controller: the one to move (empty: the first on this object or its parents).")]
        public CharacterController characterController;
        [Tooltip("Metres to avatar units for root motion; 0 = automatic from the hips heights.")]
        public float rootScale = 0f;
        [Tooltip("Extra smoothing time constant in seconds (0 = none; the interpolation already smooths jitter).")]
        [Range(0f, 0.5f)] public float smoothingSeconds = 0f;
        [Tooltip("Smooth with unscaled time, so the avatar keeps following the performer while Time.timeScale is 0 (a paused game).")]
        public bool useUnscaledTime = true;
        [Tooltip("Swap left and right: the avatar moves like a mirror image.")]
        public bool mirror = false;
        [Tooltip("Per SMPL joint (pelvis, L_hip, ...): unticked bones are left to the Animator.")]
        public bool[] boneMask = DefaultMask();
        [Tooltip("When the performer's frames stop (the connection's Stale Timeout): blend back to the Animator's pose, or hold the last pose.")]
        public StaleFallback whenStale = StaleFallback.BlendToAnimator;
        [Tooltip("Seconds to blend to the fallback when frames stop, and back to the performer when they return (0: at once).")]
        [Range(0f, 2f)] public float blendSeconds = 0.3f;

        Animator _animator;
        Retargeter _retargeter;             // a plain object: null again after a domain reload
        AvatarDriver _driver;
        RigSnapshot _snapshot;
        bool _wrote;                        // the rig holds our pose from the last LateUpdate
        readonly bool[] _restoreRot = new bool[Protocol.NumJoints];
        readonly bool[] _restorePos = new bool[Protocol.NumJoints];
        PerformerBuffer _source;            // SetSource: poses from elsewhere (the game's network)
        Vec3[] _sourceOffsets;
        [NonSerialized] bool _setupTried;   // so LateUpdate sets up again after one
        readonly RetargetOptions _options = new RetargetOptions();

        /// <summary>After Setup: how many bones were found, and which missing ones are virtual
        /// joints (their children placed through them), for the inspector.</summary>
        public string BonesSummary { get; private set; }

        /// <summary>Raised on the main thread after each LateUpdate that wrote the pose (from
        /// the stream, held or blending), root motion applied: for IK, cameras, game logic.</summary>
        public event Action<FipAvatar> PoseUpdated;
        [Tooltip("Invoked after each frame the pose is written (as the PoseUpdated event).")]
        public UnityEngine.Events.UnityEvent onPoseUpdated = new UnityEngine.Events.UnityEvent();

        /// <summary>True while this performer's frames arrive: false once none came for the
        /// connection's staleTimeoutS, the link dropped, or the server stopped listing them.</summary>
        public bool Receiving { get { return _driver != null && _driver.Receiving; } }
        /// <summary>How much of the performer is on the avatar (1 fully; 0: the Animator's pose).</summary>
        public float Weight { get { return _driver == null ? 0f : (float)_driver.Weight; } }
        public long LastSeq { get { return _driver == null ? 0 : _driver.LastSeq; } }
        public int LastFlags { get { return _driver == null ? 0 : _driver.LastFlags; } }

        /// <summary>Drive this avatar from a buffer of your own instead of the connection: poses
        /// received over the game's network (PoseReceiver.Buffer), a replay. restOffsets: the
        /// performer's skeleton (Unity convention) or null. SetSource(null, null) goes back to
        /// the connection.</summary>
        public void SetSource(PerformerBuffer buffer, Vec3[] restOffsets)
        {
            _source = buffer;
            _sourceOffsets = restOffsets;
        }

        /// <summary>The time step smoothing and blending use this frame: unscaled unless told
        /// otherwise, as Time.deltaTime is 0 while the game is paused and the filter would freeze
        /// the avatar.</summary>
        public float SmoothingDeltaTime { get { return useUnscaledTime ? Time.unscaledDeltaTime : Time.deltaTime; } }

        public static bool[] DefaultMask()
        {
            var m = new bool[Protocol.NumJoints];
            for (int i = 0; i < m.Length; i++) m[i] = true;
            return m;
        }

        /// <summary>The HumanBodyBones of each SMPL joint; null for the hand ends.</summary>
        public static HumanBodyBones?[] BoneMap()
        {
            var map = new HumanBodyBones?[Protocol.NumJoints];
            for (int j = 0; j < map.Length; j++)
                if (Protocol.HumanoidBones[j] != null)
                    map[j] = (HumanBodyBones)Enum.Parse(typeof(HumanBodyBones), Protocol.HumanoidBones[j]);
            return map;
        }

        public FipConnection Connection { get { return connection != null ? connection : FipConnection.Default; } }

        void Start() { Setup(); }

        /// <summary>Find the bones and capture the rest pose; call again after changing the rig.</summary>
        public bool Setup()
        {
            _setupTried = true;
            if (_wrote && _retargeter != null)
            {
                // Set up again while driven: put the bones back first, so the new snapshot
                // (what OnDisable and the blend-back return to) is the avatar's own pose.
                SetOptions();
                RestoreMasks(false);
                _snapshot.Restore(_restoreRot, _restorePos);
                _wrote = false;
            }
            _animator = GetComponent<Animator>();
            if (_animator == null || !_animator.isHuman)
            {
                Debug.LogWarning("FIP Bridge: " + name + " needs an Animator with a Humanoid avatar (Rig > Animation Type: Humanoid).", this);
                enabled = false;
                return false;
            }
            var map = BoneMap();
            var bones = new IRigTransform[Protocol.NumJoints];
            var present = new bool[Protocol.NumJoints];
            for (int j = 0; j < bones.Length; j++)
            {
                Transform t = map[j].HasValue ? _animator.GetBoneTransform(map[j].Value) : null;
                bones[j] = t == null ? null : new UnityRigTransform(t);
                present[j] = t != null;
            }
            string warning = Retargeter.RigWarning(present);
            if (warning != null) Debug.LogWarning("FIP Bridge: " + name + ": " + warning + ".", this);
            if (Array.IndexOf(present, true) < 0)
            {
                enabled = false;
                return false;
            }
            var transforms = new Transform[Protocol.NumJoints];
            for (int j = 0; j < bones.Length; j++) transforms[j] = bones[j] == null ? null : ((UnityRigTransform)bones[j]).Transform;
            _snapshot = new RigSnapshot(transforms);   // before anything moves
            _wrote = false;
            _retargeter = new Retargeter(new UnityRigTransform(transform), bones);
            _driver = new AvatarDriver(_retargeter);
            var virtualJoints = new System.Text.StringBuilder();
            for (int j = 0; j < Protocol.NumJoints; j++)
                if (_retargeter.IsVirtual(j)) virtualJoints.Append(virtualJoints.Length > 0 ? ", " : "").Append(Protocol.HumanoidBones[j]);
            BonesSummary = _retargeter.BoneCount + " of 22 bones" + (virtualJoints.Length > 0 ? "; placed through virtual joints: " + virtualJoints : "");
            CaptureRestPose();
            return true;
        }

        /// <summary>Record the rest rotations: from the Avatar's stored T-pose, or the current pose.</summary>
        public void CaptureRestPose()
        {
            if (_retargeter == null) { Setup(); return; }
            if (restPose == RestPoseSource.AvatarTPose)
            {
                using (new AvatarTPose(_animator)) _retargeter.CaptureRest();
            }
            else _retargeter.CaptureRest();
        }

        void OnEnable()
        {
            if (_snapshot != null) _snapshot.Take();   // the pose to come back to, as it is now
        }

        void OnDisable()
        {
            if (_retargeter == null) return;
            if (_wrote)
            {
                SetOptions();
                RestoreMasks(false);
                _snapshot.Restore(_restoreRot, _restorePos);
            }
            _wrote = false;
            _driver.Reset();   // re-enabled: blend in again from the Animator's pose
        }

        void SetOptions()
        {
            _options.Mirror = mirror;
            _options.RootMotion = rootMotion;
            _options.RootScale = rootScale;
            _options.SmoothingSeconds = smoothingSeconds;
            _options.Mask = boneMask;
            _options.RootMotionTo = rootMotionTarget == FipRootMotionTarget.Hips ? RootMotionTarget.Hips : RootMotionTarget.Root;
        }

        /// <summary>What to put back: the bones we write; rotations and the hips only when no
        /// Animator controller writes them (it has already run this frame).</summary>
        void RestoreMasks(bool animated)
        {
            for (int j = 0; j < Protocol.NumJoints; j++)
            {
                _restoreRot[j] = !animated && _retargeter.Writes(j, _options);
                _restorePos[j] = _retargeter.WritesPosition(j, _options, true) && (j != 0 || !animated);
            }
        }

        void LateUpdate()
        {
            if (_retargeter == null)
            {
                // Start does not run again after "Recompile and Continue Playing".
                if (_setupTried || !Setup()) return;
            }
            PerformerBuffer buffer = _source;
            Vec3[] offsets = _sourceOffsets;
            if (buffer == null)
            {
                FipConnection c = Connection;
                FipSession session = c == null ? null : c.Session;
                buffer = session == null ? null : session.Buffer(performerId);
                offsets = session == null ? null : session.RestOffsets(performerId);
            }
            SetOptions();
            if (_wrote)
            {
                RestoreMasks(_animator.enabled && _animator.runtimeAnimatorController != null);
                _snapshot.Restore(_restoreRot, _restorePos);
            }
            _driver.Fallback = whenStale;
            _driver.BlendSeconds = blendSeconds;
            _wrote = _driver.Update(buffer, FipClient.Now, SmoothingDeltaTime, _options, offsets);
            if (!_wrote) return;
            MoveRoot(_retargeter.RootDelta);
            var handler = PoseUpdated;
            if (handler != null) handler(this);
            onPoseUpdated.Invoke();
        }

        void MoveRoot(Vec3 delta)
        {
            if (delta.X == 0 && delta.Z == 0) return;
            Vector3 d = FipUnityMath.ToUnity(delta);
            if (rootMotionTarget == FipRootMotionTarget.CharacterController)
            {
                if (characterController == null) characterController = GetComponentInParent<CharacterController>();
                if (characterController != null) { characterController.Move(d); return; }
            }
            transform.position = transform.position + d;
        }

        // Convenience for UI buttons: commands for this avatar's performer.
        public void Calibrate() { var c = Connection; if (c != null) c.Calibrate(performerId); }
        public void YawReset() { var c = Connection; if (c != null) c.YawReset(performerId); }
    }
}
