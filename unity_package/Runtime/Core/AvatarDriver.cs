// What FipAvatar does each LateUpdate, without UnityEngine, so it runs on stub rigs and
// against the live server in tests: sample the performer, retarget, and when the stream goes
// stale (no frame for the buffer's StaleSeconds, the link dropped, the performer removed)
// either hold the last pose or blend back to the pose the rig had when Update was called (the
// Animator's, in Unity) over BlendSeconds. Returning frames blend in over the same time, so
// neither a drop nor a recovery pops.
// The last applied pose is kept relative to the avatar root, so a held avatar goes where its
// root goes (a player walking, a vehicle) instead of staying where the stream left it.
// Allocates nothing per call.
using System;

namespace FipBridge
{
    public enum StaleFallback
    {
        /// <summary>Blend to the Animator's pose over BlendSeconds; frames returning blend back in.</summary>
        BlendToAnimator,
        /// <summary>Keep the last received pose until frames return.</summary>
        Hold,
    }

    public class AvatarDriver
    {
        const int N = Protocol.NumJoints;
        public readonly Retargeter Retargeter;
        public StaleFallback Fallback = StaleFallback.BlendToAnimator;
        /// <summary>Seconds to blend between the stream and the fallback, both ways (0: switch at once).</summary>
        public double BlendSeconds = 0.3;

        readonly Quat[] _local = new Quat[N];
        readonly Quat[] _heldRot = new Quat[N];    // last applied, root-relative
        readonly Vec3[] _heldPos = new Vec3[N];    // root-relative, where _writesPos
        readonly bool[] _writes = new bool[N];     // rotations the held pose covers
        readonly bool[] _writesPos = new bool[N];
        readonly Quat[] _fromRot = new Quat[N];    // the rig's pose before this Update (world)
        readonly Vec3[] _fromPos = new Vec3[N];
        bool _hasHeld;
        double _weight;

        public AvatarDriver(Retargeter retargeter)
        {
            if (retargeter == null) throw new ArgumentNullException("retargeter");
            Retargeter = retargeter;
        }

        /// <summary>True when the last Update had a fresh pose from the stream.</summary>
        public bool Receiving { get; private set; }
        /// <summary>How much of the stream (or the held pose) is on the rig: 1 fully, 0 not at all.</summary>
        public double Weight { get { return _weight; } }
        /// <summary>A pose has been applied since the last Reset (something to hold or blend from).</summary>
        public bool HasPose { get { return _hasHeld; } }
        public long LastSeq { get; private set; }
        public int LastFlags { get; private set; }

        /// <summary>Forget the held pose; the next frames blend in from the rig's pose (OnDisable).</summary>
        public void Reset()
        {
            _hasHeld = false;
            _weight = 0;
            Receiving = false;
        }

        /// <summary>One rendered frame: buffer (null: no source) sampled at now; dt the frame's
        /// time step (blend and smoothing). Returns whether the rig was written.</summary>
        public bool Update(PerformerBuffer buffer, double now, double dt, RetargetOptions o, Vec3[] restOffsets)
        {
            Vec3 root = Vec3.Zero;
            bool hasRoot = false;
            FrameMessage newest = null;
            bool fresh = buffer != null && buffer.Sample(now, _local, out root, out hasRoot, out newest);
            if (!fresh) Retargeter.ResetRootMotion();   // no motion while stale, none carried over the gap
            Receiving = fresh;
            if (fresh) { LastSeq = newest.Seq; LastFlags = newest.Flags; }

            double step = BlendSeconds > 0 && FipMath.Finite(dt) ? Math.Max(0, dt) / BlendSeconds : 1.0;
            if (fresh) _weight = Math.Min(1.0, _weight + step);
            else if (Fallback == StaleFallback.BlendToAnimator || !_hasHeld) _weight = Math.Max(0.0, _weight - step);
            if (!fresh && (!_hasHeld || _weight <= 0)) return false;   // the rig's own pose stands

            if (fresh)
                for (int j = 0; j < N; j++)
                {
                    _writes[j] = Retargeter.Writes(j, o);
                    _writesPos[j] = Retargeter.WritesPosition(j, o, hasRoot);
                }
            bool blend = _weight < 1.0;
            if (blend) Capture(_fromRot, _fromPos);

            Quat rootRot = Retargeter.Root.Rotation.Normalized();
            Vec3 rootPos = Retargeter.Root.Position;
            if (fresh)
            {
                Retargeter.Apply(_local, hasRoot, root, o, dt, restOffsets);
                Remember(rootRot, rootPos);
                if (!blend) return true;
            }
            // Parents first (SMPL order), so each bone's world values are set under its final parent.
            for (int j = 0; j < N; j++)
            {
                if (!_writes[j]) continue;
                IRigTransform b = Retargeter.Bone(j);
                Quat held = rootRot * _heldRot[j];
                b.Rotation = (blend ? Quat.Slerp(_fromRot[j], held, _weight) : held).Normalized();
                if (!_writesPos[j]) continue;
                Vec3 heldPos = rootPos + rootRot * _heldPos[j];
                b.Position = blend ? Vec3.Lerp(_fromPos[j], heldPos, _weight) : heldPos;
            }
            return true;
        }

        void Capture(Quat[] rot, Vec3[] pos)
        {
            for (int j = 0; j < N; j++)
            {
                if (!_writes[j]) continue;
                IRigTransform b = Retargeter.Bone(j);
                rot[j] = b.Rotation;
                if (_writesPos[j]) pos[j] = b.Position;
            }
        }

        void Remember(Quat rootRot, Vec3 rootPos)
        {
            Quat inv = rootRot.Conjugate();
            for (int j = 0; j < N; j++)
            {
                if (!_writes[j]) continue;
                IRigTransform b = Retargeter.Bone(j);
                _heldRot[j] = (inv * b.Rotation).Normalized();
                if (_writesPos[j]) _heldPos[j] = inv * (b.Position - rootPos);
            }
            _hasHeld = true;
        }
    }
}
