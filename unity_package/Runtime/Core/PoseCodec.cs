// A compact, versioned pose for a game's own network (issue 26): what the mocap player's
// machine sends so remote players see its avatar without a link to the mocap PC. The server's
// msgpack frame is about 580 bytes; this is 128 (119 without root motion).
//
// Pose message, version 1, little-endian:
//   u8 version (1) | u8 kind (1 = pose) | u8 contents (bit 0: root position; others 0)
//   u8 flags (the frame's flags, low 8 bits) | u32 seq (low 32 bits) | u48 t_us
//   [3 x s24 root position, 0.1 mm: +-838 m]   when contents bit 0
//   22 rotations (SMPL joints 0..21; the hand ends 22, 23 have no Humanoid bone and decode as
//   identity), smallest three: 2 bits for the largest component's index, then the other three
//   (sign-flipped so the largest is positive), each in [-1/sqrt2, 1/sqrt2] as 12 bits,
//   packed LSB first, 38 bits a joint, 105 bytes. Worst round-trip error about 0.05 deg.
// Skeleton message (kind 2), sent now and then: u8 version | u8 kind | 24 x 3 x s16 rest
// offsets (Unity convention, 0.1 mm: +-3.2 m), 146 bytes: root scale and virtual joints.
// Decoders refuse another version or kind and nonzero reserved bits, so a newer sender is
// noticed, not misread. Encode and TryDecode allocate nothing.
using System;

namespace FipBridge
{
    public static class PoseCodec
    {
        public const byte Version = 1;
        public const byte KindPose = 1, KindSkeleton = 2;
        public const int Joints = 22;
        const int Bits = 12;
        const int HeaderBytes = 14, RootBytes = 9;
        const int RotationBytes = (Joints * (2 + 3 * Bits) + 7) / 8;
        public const int MaxPoseBytes = HeaderBytes + RootBytes + RotationBytes;   // 128
        public const int SkeletonBytes = 2 + Protocol.NumJoints * 6;               // 146
        const double Range = 0.70710678118654752;   // a non-largest component of a unit quaternion is at most 1/sqrt2
        const int Max = (1 << Bits) - 1;
        const double RootStep = 1e-4, OffsetStep = 1e-4;

        /// <summary>The size of a pose message for this frame.</summary>
        public static int PoseBytes(FrameMessage f) { return HeaderBytes + RotationBytes + (f.HasRootPosition ? RootBytes : 0); }

        /// <summary>Write a pose message (Performer, LatencyUs and Positions are not sent).
        /// Returns its length; into needs MaxPoseBytes from offset.</summary>
        public static int Encode(FrameMessage f, byte[] into, int offset)
        {
            if (into == null || offset < 0 || into.Length - offset < PoseBytes(f)) throw new ArgumentException("the buffer needs PoseCodec.MaxPoseBytes bytes");
            int p = offset;
            into[p++] = Version;
            into[p++] = KindPose;
            into[p++] = (byte)(f.HasRootPosition ? 1 : 0);
            into[p++] = (byte)f.Flags;
            PutUInt(into, ref p, (ulong)f.Seq, 4);
            PutUInt(into, ref p, (ulong)f.TimeUs, 6);
            if (f.HasRootPosition)
            {
                PutInt(into, ref p, f.RootPosition.X / RootStep, 3);
                PutInt(into, ref p, f.RootPosition.Y / RootStep, 3);
                PutInt(into, ref p, f.RootPosition.Z / RootStep, 3);
            }
            Array.Clear(into, p, RotationBytes);
            int bit = p * 8;
            for (int j = 0; j < Joints; j++) PutQuat(into, ref bit, f.Rotations[j]);
            return p + RotationBytes - offset;
        }

        /// <summary>Read a pose message into `into` (its Rotations reused; Performer kept;
        /// Positions dropped). False, with a reason, for anything but a whole version-1 pose.</summary>
        public static bool TryDecode(byte[] data, int offset, int count, FrameMessage into, out string error)
        {
            error = Check(data, offset, count, KindPose, HeaderBytes + RotationBytes);
            if (error != null) return false;
            int p = offset + 2;
            byte contents = data[p++];
            if ((contents & ~1) != 0) { error = "reserved content bits set (a newer encoding?)"; return false; }
            bool root = (contents & 1) != 0;
            if (count != HeaderBytes + RotationBytes + (root ? RootBytes : 0)) { error = "length " + count + " is not a version-1 pose's"; return false; }
            if (into.Rotations == null || into.Rotations.Length != Protocol.NumJoints) into.Rotations = new Quat[Protocol.NumJoints];
            into.Flags = data[p++];
            into.Seq = (long)GetUInt(data, ref p, 4);
            into.TimeUs = (long)GetUInt(data, ref p, 6);
            into.HasRootPosition = root;
            into.RootPosition = Vec3.Zero;
            if (root) into.RootPosition = new Vec3(GetInt(data, ref p, 3) * RootStep, GetInt(data, ref p, 3) * RootStep, GetInt(data, ref p, 3) * RootStep);
            into.LatencyUs = 0;
            into.Positions = null;
            int bit = p * 8;
            for (int j = 0; j < Joints; j++) into.Rotations[j] = GetQuat(data, ref bit);
            for (int j = Joints; j < Protocol.NumJoints; j++) into.Rotations[j] = Quat.Identity;
            return true;
        }

        /// <summary>Write a skeleton message: the performer's 24 rest offsets (Unity convention, m).</summary>
        public static int EncodeSkeleton(Vec3[] offsets, byte[] into, int offset)
        {
            if (offsets == null || offsets.Length != Protocol.NumJoints) throw new ArgumentException("offsets needs 24 entries");
            if (into == null || offset < 0 || into.Length - offset < SkeletonBytes) throw new ArgumentException("the buffer needs PoseCodec.SkeletonBytes bytes");
            int p = offset;
            into[p++] = Version;
            into[p++] = KindSkeleton;
            foreach (Vec3 v in offsets)
            {
                PutInt(into, ref p, v.X / OffsetStep, 2);
                PutInt(into, ref p, v.Y / OffsetStep, 2);
                PutInt(into, ref p, v.Z / OffsetStep, 2);
            }
            return SkeletonBytes;
        }

        public static bool TryDecodeSkeleton(byte[] data, int offset, int count, Vec3[] into, out string error)
        {
            error = Check(data, offset, count, KindSkeleton, SkeletonBytes);
            if (error == null && count != SkeletonBytes) error = "length " + count + " is not a version-1 skeleton's";
            if (error == null && (into == null || into.Length != Protocol.NumJoints)) error = "into needs 24 entries";
            if (error != null) return false;
            int p = offset + 2;
            for (int j = 0; j < Protocol.NumJoints; j++)
                into[j] = new Vec3(GetInt(data, ref p, 2) * OffsetStep, GetInt(data, ref p, 2) * OffsetStep, GetInt(data, ref p, 2) * OffsetStep);
            return true;
        }

        /// <summary>The message's kind (KindPose, KindSkeleton), or 0 when it is not a version-1 message.</summary>
        public static byte KindOf(byte[] data, int offset, int count)
        {
            return data != null && count >= 2 && offset >= 0 && offset + count <= data.Length && data[offset] == Version ? data[offset + 1] : (byte)0;
        }

        static string Check(byte[] data, int offset, int count, byte kind, int atLeast)
        {
            if (data == null || offset < 0 || count < 0 || offset + count > data.Length) return "bad buffer range";
            if (count < 2) return "too short";
            if (data[offset] != Version) return "version " + data[offset] + " (this decoder reads version " + Version + ")";
            if (data[offset + 1] != kind) return "kind " + data[offset + 1] + ", expected " + kind;
            return count < atLeast ? "truncated: " + count + " bytes" : null;
        }

        static double Component(Quat q, int i) { return i == 0 ? q.W : i == 1 ? q.X : i == 2 ? q.Y : q.Z; }

        static void PutQuat(byte[] b, ref int bit, Quat q)
        {
            q = q.Normalized();
            int largest = 0;
            for (int i = 1; i < 4; i++) if (Math.Abs(Component(q, i)) > Math.Abs(Component(q, largest))) largest = i;
            double sign = Component(q, largest) < 0 ? -1 : 1;   // q and -q are the same rotation
            PutBits(b, ref bit, (uint)largest, 2);
            for (int i = 0; i < 4; i++)
            {
                if (i == largest) continue;
                double v = Math.Max(-Range, Math.Min(Range, Component(q, i) * sign));
                PutBits(b, ref bit, (uint)Math.Round((v + Range) / (2 * Range) * Max), Bits);
            }
        }

        static Quat GetQuat(byte[] b, ref int bit)
        {
            int largest = (int)GetBits(b, ref bit, 2);
            double w = 0, x = 0, y = 0, z = 0, sum = 0;
            for (int i = 0; i < 4; i++)
            {
                if (i == largest) continue;
                double v = GetBits(b, ref bit, Bits) / (double)Max * (2 * Range) - Range;
                sum += v * v;
                if (i == 0) w = v; else if (i == 1) x = v; else if (i == 2) y = v; else z = v;
            }
            double l = Math.Sqrt(Math.Max(0, 1 - sum));
            if (largest == 0) w = l; else if (largest == 1) x = l; else if (largest == 2) y = l; else z = l;
            return new Quat(w, x, y, z).Normalized();
        }

        static void PutBits(byte[] b, ref int bit, uint value, int n)
        {
            for (int i = 0; i < n; i++, bit++)
                if (((value >> i) & 1) != 0) b[bit >> 3] |= (byte)(1 << (bit & 7));
        }

        static uint GetBits(byte[] b, ref int bit, int n)
        {
            uint v = 0;
            for (int i = 0; i < n; i++, bit++)
                if ((b[bit >> 3] & (1 << (bit & 7))) != 0) v |= 1u << i;
            return v;
        }

        static void PutUInt(byte[] b, ref int p, ulong v, int bytes)
        {
            for (int i = 0; i < bytes; i++) b[p++] = (byte)(v >> (8 * i));
        }

        static ulong GetUInt(byte[] b, ref int p, int bytes)
        {
            ulong v = 0;
            for (int i = 0; i < bytes; i++) v |= (ulong)b[p++] << (8 * i);
            return v;
        }

        /// <summary>A signed value in `bytes` bytes, rounded and clamped (non-finite: 0).</summary>
        static void PutInt(byte[] b, ref int p, double v, int bytes)
        {
            long max = (1L << (8 * bytes - 1)) - 1;
            long x = FipMath.Finite(v) ? (long)Math.Round(Math.Max(-max, Math.Min(max, v))) : 0;
            PutUInt(b, ref p, (ulong)x, bytes);
        }

        static long GetInt(byte[] b, ref int p, int bytes)
        {
            ulong v = GetUInt(b, ref p, bytes);
            int shift = 64 - 8 * bytes;
            return (long)(v << shift) >> shift;   // sign-extend
        }
    }
}
