// A per-performer jitter buffer. The receive thread pushes frames as they arrive; the render
// thread samples a pose "delay" seconds in the past, slerping between the two frames around
// that time, so uneven network arrival never shows as stutter. Clocks: the server stamps
// each frame (t_us); we map server time to local time by the smallest (arrival - stamp) seen
// in the buffer (the least-delayed frame), which follows drift as old frames leave.
// All clocks are passed in (seconds), so the buffer is deterministic and testable.
// Frames are copied into frames the buffer owns (one per ring slot, made once), so pushing
// and sampling allocate nothing in steady state.
// Staleness: the newest frame is held past its time only for StaleSeconds; after that Sample
// says there is no pose, so a dropped link or a frozen server never shows as a frozen avatar
// (the watchdog that re-opens the link waits seconds; a game cannot).
using System;

namespace FipBridge
{
    public class PerformerBuffer
    {
        struct Entry
        {
            public FrameMessage Frame;
            public double ServerS;     // t_us in seconds
            public double ArrivalS;    // local clock
        }

        readonly object _lock = new object();
        readonly Entry[] _ring;
        readonly FrameMessage _sampled = new FrameMessage();
        int _count, _head;   // _head: index of the newest entry
        double _delay;
        double _stale = DefaultStaleSeconds;

        /// <summary>The default StaleSeconds: 15 frames at 60 fps, well above Wi-Fi jitter.</summary>
        public const double DefaultStaleSeconds = 0.25;

        public readonly int PerformerId;

        // Statistics (read without the lock: approximate on purpose).
        public long FramesReceived { get; private set; }
        /// <summary>Frames that came late or twice (seq not above the newest) and were dropped.</summary>
        public long FramesOutOfOrder { get; private set; }
        /// <summary>Sequence numbers never received (network or server-side drops).</summary>
        public long FramesMissed { get; private set; }
        /// <summary>Times the stream restarted (seq or clock went backwards: a server restart).</summary>
        public long Resets { get; private set; }
        public double LastArrivalS { get; private set; }

        public PerformerBuffer(int performerId, double delaySeconds = 1.0 / 30.0, int capacity = 32)
        {
            if (capacity < 2) throw new ArgumentOutOfRangeException("capacity");
            PerformerId = performerId;
            _ring = new Entry[capacity];
            DelaySeconds = delaySeconds;
        }

        /// <summary>How far behind the newest data the pose is sampled; about two frame periods
        /// hides ordinary network jitter. 0 gives the newest frame, no interpolation.</summary>
        public double DelaySeconds
        {
            get { lock (_lock) return _delay; }
            set { lock (_lock) _delay = FipMath.Finite(value) && value > 0 ? value : 0; }
        }

        /// <summary>No frame for this long (local clock): Sample returns false until the next
        /// one. Keep it above DelaySeconds plus a frame. 0 = never stale.</summary>
        public double StaleSeconds
        {
            get { lock (_lock) return _stale; }
            set { lock (_lock) _stale = FipMath.Finite(value) && value > 0 ? value : 0; }
        }

        /// <summary>True when frames are buffered and the newest arrived within StaleSeconds of now.</summary>
        public bool IsFresh(double nowSeconds)
        {
            lock (_lock) return _count > 0 && (_stale <= 0 || nowSeconds - LastArrivalS <= _stale);
        }

        public int Count { get { lock (_lock) return _count; } }

        /// <summary>A copy of the newest frame, or null (allocates: for tools and tests).</summary>
        public FrameMessage Latest
        {
            get { lock (_lock) return _count == 0 ? null : _ring[_head].Frame.Clone(); }
        }

        /// <summary>Copy the newest frame into `into` (no allocation once into has its arrays);
        /// false when the buffer is empty or stale at now. For senders (PoseSender).</summary>
        public bool CopyNewest(FrameMessage into, double nowSeconds)
        {
            lock (_lock)
            {
                if (_count == 0 || (_stale > 0 && nowSeconds - LastArrivalS > _stale)) return false;
                into.CopyFrom(_ring[_head].Frame);
                return true;
            }
        }

        public void Clear()
        {
            lock (_lock) { _count = 0; }
        }

        /// <summary>Add a frame (already in Unity's convention). The buffer copies it, so the
        /// caller may reuse the frame afterwards.</summary>
        public void Push(FrameMessage frame, double arrivalSeconds)
        {
            if (frame == null) throw new ArgumentNullException("frame");
            lock (_lock)
            {
                FramesReceived++;
                LastArrivalS = arrivalSeconds;
                double serverS = frame.TimeUs * 1e-6;
                if (_count > 0)
                {
                    Entry newest = _ring[_head];
                    // One WebSocket never reorders, so a seq far back (or the clock) is a restart.
                    bool restarted = frame.Seq < newest.Frame.Seq - 60 || serverS < newest.ServerS - 1.0;
                    if (restarted)
                    {
                        Resets++;
                        _count = 0;
                    }
                    else if (frame.Seq <= newest.Frame.Seq)
                    {
                        FramesOutOfOrder++;
                        return;
                    }
                    else
                    {
                        FramesMissed += frame.Seq - newest.Frame.Seq - 1;
                    }
                }
                _head = (_head + 1) % _ring.Length;
                FrameMessage slot = _ring[_head].Frame ?? new FrameMessage();   // made once per slot
                slot.CopyFrom(frame);
                _ring[_head] = new Entry { Frame = slot, ServerS = serverS, ArrivalS = arrivalSeconds };
                if (_count < _ring.Length) _count++;
            }
        }

        Entry At(int age) { return _ring[(_head - age + _ring.Length) % _ring.Length]; }

        /// <summary>Fill local[24] (Unity convention, local to parent) with the pose at
        /// now - delay. Returns false while the buffer is empty or stale (nothing arrived for
        /// StaleSeconds; local is then left as it was). Holds the newest frame rather
        /// than extrapolating past it. newest is a copy of the newest frame that the buffer
        /// reuses: valid until the next Sample (read it on the thread that samples).</summary>
        public bool Sample(double nowSeconds, Quat[] local, out Vec3 root, out bool hasRoot, out FrameMessage newest)
        {
            if (local == null || local.Length < Protocol.NumJoints) throw new ArgumentException("local needs 24 entries");
            lock (_lock)
            {
                root = Vec3.Zero; hasRoot = false; newest = null;
                if (_count == 0 || (_stale > 0 && nowSeconds - LastArrivalS > _stale)) return false;
                _sampled.CopyFrom(_ring[_head].Frame);
                newest = _sampled;

                double offset = double.MaxValue;   // local - server, from the least-delayed frame
                for (int age = 0; age < _count; age++)
                {
                    Entry e = At(age);
                    offset = Math.Min(offset, e.ArrivalS - e.ServerS);
                }
                double target = nowSeconds - offset - _delay;

                Entry b = At(0), a = b;
                double t = 0;
                if (target < b.ServerS)
                {
                    int age = 1;
                    while (age < _count && At(age).ServerS > target) age++;
                    if (age >= _count) { a = b = At(_count - 1); }
                    else
                    {
                        a = At(age); b = At(age - 1);
                        double span = b.ServerS - a.ServerS;
                        t = span > 0 ? (target - a.ServerS) / span : 1.0;
                    }
                }
                Interpolate(a.Frame, b.Frame, t, local, out root, out hasRoot);
                return true;
            }
        }

        /// <summary>The pose between two frames: slerp per joint, lerp of the root.</summary>
        public static void Interpolate(FrameMessage a, FrameMessage b, double t, Quat[] local, out Vec3 root, out bool hasRoot)
        {
            t = Math.Max(0.0, Math.Min(1.0, t));
            for (int j = 0; j < Protocol.NumJoints; j++) local[j] = Quat.Slerp(a.Rotations[j], b.Rotations[j], t);
            hasRoot = a.HasRootPosition && b.HasRootPosition;
            root = hasRoot ? Vec3.Lerp(a.RootPosition, b.RootPosition, t) : (b.HasRootPosition ? b.RootPosition : Vec3.Zero);
            hasRoot = hasRoot || b.HasRootPosition;
        }

        /// <summary>Frames per second over the buffered window, from the server's stamps.</summary>
        public double FrameRate
        {
            get
            {
                lock (_lock)
                {
                    if (_count < 2) return 0;
                    Entry newest = At(0), oldest = At(_count - 1);
                    double span = newest.ServerS - oldest.ServerS;
                    long frames = newest.Frame.Seq - oldest.Frame.Seq;
                    return span > 0 ? frames / span : 0;
                }
            }
        }
    }
}
