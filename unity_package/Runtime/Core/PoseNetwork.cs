// Poses over the game's own network, transport-neutral (issue 26): the mocap player's machine
// polls a PoseSender each frame, which hands PoseCodec messages to an IPoseTransport the game
// implements (Netcode for GameObjects, Mirror, Photon, a UDP socket: see Samples~/NetworkPose);
// every other machine feeds what arrives to a PoseReceiver, whose PerformerBuffer interpolates
// between received poses (and goes stale) exactly as for the server's frames, so a FipAvatar
// driven by it (FipAvatar.SetSource) looks the same as the local one, a delay later.
// Unreliable, unordered delivery is fine: late and repeated poses are dropped by seq.
using System;

namespace FipBridge
{
    /// <summary>What the game's network layer implements: deliver these bytes to the other
    /// players (copy them: the array is reused). Unreliable delivery is enough.</summary>
    public interface IPoseTransport
    {
        void Send(byte[] data, int offset, int count);
    }

    public class PoseSender
    {
        readonly IPoseTransport _transport;
        readonly byte[] _buffer = new byte[Math.Max(PoseCodec.MaxPoseBytes, PoseCodec.SkeletonBytes)];
        readonly FrameMessage _newest = new FrameMessage();
        long _lastSeq = long.MinValue;
        double _lastSendS = double.NegativeInfinity, _lastSkeletonS = double.NegativeInfinity;
        Vec3[] _lastSkeleton;

        /// <summary>Poses per second at most (0: every new frame). 30 is smooth after interpolation.</summary>
        public double RateHz = 30;
        /// <summary>The skeleton goes out when it changes and this often (for players who join late).</summary>
        public double SkeletonEverySeconds = 2;
        public long PosesSent { get; private set; }
        public long SkeletonsSent { get; private set; }
        public long BytesSent { get; private set; }

        public PoseSender(IPoseTransport transport)
        {
            if (transport == null) throw new ArgumentNullException("transport");
            _transport = transport;
        }

        /// <summary>Once per game frame: sends the skeleton when due and the buffer's newest
        /// frame when it is new, fresh and the rate allows. Returns whether a pose went out.</summary>
        public bool Poll(PerformerBuffer buffer, Vec3[] restOffsets, double nowSeconds)
        {
            if (restOffsets != null && (!ReferenceEquals(restOffsets, _lastSkeleton) || nowSeconds - _lastSkeletonS >= SkeletonEverySeconds))
            {
                int n = PoseCodec.EncodeSkeleton(restOffsets, _buffer, 0);
                _transport.Send(_buffer, 0, n);
                _lastSkeleton = restOffsets;
                _lastSkeletonS = nowSeconds;
                SkeletonsSent++;
                BytesSent += n;
            }
            if (buffer == null || !buffer.CopyNewest(_newest, nowSeconds)) return false;
            return Send(_newest, nowSeconds);
        }

        /// <summary>Send one frame (Unity convention) if it is newer than the last sent and the
        /// rate allows; 0.75 of the period, so a 60 fps loop sends every second frame at 30 Hz.</summary>
        public bool Send(FrameMessage frame, double nowSeconds)
        {
            if (frame.Seq == _lastSeq) return false;
            if (RateHz > 0 && nowSeconds - _lastSendS < 0.75 / RateHz) return false;
            int n = PoseCodec.Encode(frame, _buffer, 0);
            _transport.Send(_buffer, 0, n);
            _lastSeq = frame.Seq;
            _lastSendS = nowSeconds;
            PosesSent++;
            BytesSent += n;
            return true;
        }
    }

    public class PoseReceiver
    {
        readonly object _lock = new object();
        readonly FrameMessage _frame = new FrameMessage();
        readonly Vec3[] _skeleton = new Vec3[Protocol.NumJoints];
        Vec3[] _restOffsets;

        /// <summary>Received poses, interpolated DelaySeconds behind the newest: give it to
        /// FipAvatar.SetSource (with RestOffsets).</summary>
        public readonly PerformerBuffer Buffer;
        public long Received { get; private set; }
        public long Rejected { get; private set; }
        public string LastError { get; private set; }

        /// <param name="delaySeconds">behind the newest pose: about three send periods hides
        /// internet jitter (0.1 s at 30 Hz)</param>
        /// <param name="staleSeconds">no pose for this long: the avatar falls back</param>
        public PoseReceiver(double delaySeconds = 0.1, double staleSeconds = 0.5)
        {
            Buffer = new PerformerBuffer(0, delaySeconds) { StaleSeconds = staleSeconds };
        }

        /// <summary>The sender's performer skeleton (Unity convention), null until one arrives;
        /// a new array each time it changes (the Retargeter notices by reference).</summary>
        public Vec3[] RestOffsets { get { lock (_lock) return _restOffsets; } }

        /// <summary>One message from the network (any thread); false when it was not a
        /// version-1 pose or skeleton (counted in Rejected, LastError says why).</summary>
        public bool Receive(byte[] data, int offset, int count, double nowSeconds)
        {
            lock (_lock)
            {
                string error;
                byte kind = PoseCodec.KindOf(data, offset, count);
                if (kind == PoseCodec.KindSkeleton)
                {
                    if (!PoseCodec.TryDecodeSkeleton(data, offset, count, _skeleton, out error)) return Reject(error);
                    if (_restOffsets == null || !Same(_restOffsets, _skeleton)) _restOffsets = (Vec3[])_skeleton.Clone();
                }
                else
                {
                    if (!PoseCodec.TryDecode(data, offset, count, _frame, out error)) return Reject(error);
                    Buffer.Push(_frame, nowSeconds);
                }
                Received++;
                return true;
            }
        }

        bool Reject(string error)
        {
            Rejected++;
            LastError = error;
            return false;
        }

        static bool Same(Vec3[] a, Vec3[] b)
        {
            for (int i = 0; i < a.Length; i++)
                if (a[i].X != b[i].X || a[i].Y != b[i].Y || a[i].Z != b[i].Z) return false;
            return true;
        }
    }
}
