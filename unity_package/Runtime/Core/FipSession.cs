// What a client knows about the server, fed by received messages; sans I/O (bytes and the
// local clock in, state out), thread-safe: the receive thread calls Receive, the main thread
// reads. Frames go into one PerformerBuffer per performer, converted to Unity's convention
// when the server sends the model's. Bad messages are counted and dropped, never thrown.
// The receive path allocates nothing per frame in steady state: one reused MessageDecoder,
// frames converted in place and copied into the buffers, events drained into a caller's list.
using System;
using System.Collections.Generic;
using System.Threading;

namespace FipBridge
{
    public class FipSession
    {
        readonly object _lock = new object();
        readonly Dictionary<int, PerformerBuffer> _buffers = new Dictionary<int, PerformerBuffer>();
        readonly Dictionary<int, PerformerInfo> _performers = new Dictionary<int, PerformerInfo>();
        readonly Dictionary<int, StatusMessage> _status = new Dictionary<int, StatusMessage>();
        readonly Dictionary<int, CalibrationMessage> _calibration = new Dictionary<int, CalibrationMessage>();
        readonly Dictionary<long, string> _pendingConvention = new Dictionary<long, string>();
        readonly Queue<FipMessage> _events = new Queue<FipMessage>();
        readonly object _decodeLock = new object();
        readonly MessageDecoder _decoder = new MessageDecoder();
        readonly List<int> _announcedIds = new List<int>();
        long _nextId;
        double _delay = 1.0 / 30.0;
        double _stale = PerformerBuffer.DefaultStaleSeconds;

        public const int MaxQueuedEvents = 256;

        public int MaxMessageBytes = Protocol.DefaultMaxServerMessageBytes;
        public HelloMessage Hello { get; private set; }
        /// <summary>The convention of the frames arriving now: the hello's, then that of each
        /// acknowledged subscribe (frames after an ack use the new one).</summary>
        public string Convention { get; private set; }
        public long MessagesReceived { get; private set; }
        public long DecodeErrors { get; private set; }
        public string LastDecodeError { get; private set; }
        public ErrorMessage LastServerError { get; private set; }
        /// <summary>Server-side latency of the newest frame (sample in -> message out), ms.</summary>
        public double ServerLatencyMs { get; private set; }
        /// <summary>Round trip of the last ping, ms (0 until a pong arrives).</summary>
        public double RoundTripMs { get; private set; }

        /// <summary>Each frame as buffered (Unity convention), raised on the receive thread:
        /// for recording or custom consumers. Keep handlers short. The frame object is reused
        /// for the next message: Clone() it to keep it.</summary>
        public event Action<FrameMessage> FrameReceived;

        public FipSession() { Convention = Protocol.Unity; }

        /// <summary>Interpolation delay applied to every performer's buffer.</summary>
        public double DelaySeconds
        {
            get { lock (_lock) return _delay; }
            set
            {
                lock (_lock)
                {
                    _delay = value;
                    foreach (var b in _buffers.Values) b.DelaySeconds = value;
                }
            }
        }

        /// <summary>StaleSeconds of every performer's buffer: no frame for this long and the
        /// performer has no pose (avatars fall back to hold or their Animator).</summary>
        public double StaleSeconds
        {
            get { lock (_lock) return _stale; }
            set
            {
                lock (_lock)
                {
                    _stale = value;
                    foreach (var b in _buffers.Values) b.StaleSeconds = value;
                }
            }
        }

        /// <summary>End-to-end estimate: server latency plus half the round trip, ms.</summary>
        public double LatencyMs { get { return ServerLatencyMs + RoundTripMs / 2; } }

        public long NextId() { return Interlocked.Increment(ref _nextId); }

        /// <summary>A new connection: the server will send hello again, convention resets.</summary>
        public void OnConnected()
        {
            lock (_lock)
            {
                Hello = null;
                Convention = Protocol.Unity;
                _pendingConvention.Clear();
                foreach (var b in _buffers.Values) b.Clear();   // a restarted server starts seq over
            }
        }

        /// <summary>The link is gone (closed, refused, timed out, stopped): drop every buffered
        /// frame now, so nothing samples the last pose of a server that may never return.</summary>
        public void OnDisconnected()
        {
            lock (_lock)
            {
                foreach (var b in _buffers.Values) b.Clear();
            }
        }

        /// <summary>Remember a subscribe we are sending, so its convention applies from its ack on.</summary>
        public SubscribeCommand Subscribe(SubscribeCommand cmd)
        {
            if (!cmd.Id.HasValue) cmd.Id = NextId();
            lock (_lock) _pendingConvention[cmd.Id.Value] = cmd.Convention;
            return cmd;
        }

        /// <summary>One received binary message. Returns the message, or null when it was bad
        /// (counted in DecodeErrors). A frame returned here is reused by the next call.</summary>
        public FipMessage Receive(byte[] data, int count, double nowSeconds)
        {
            lock (_decodeLock)   // one decoder; in practice only the receive thread calls this
            {
                FipMessage m;
                try { m = _decoder.Decode(data, 0, count, MaxMessageBytes); }
                catch (ProtocolException e)
                {
                    lock (_lock) { DecodeErrors++; LastDecodeError = e.Code + ": " + e.Message; }
                    return null;
                }
                var frame = m as FrameMessage;
                if (frame != null) HandleFrame(frame, true, nowSeconds);
                else Handle(m, nowSeconds);
                return m;
            }
        }

        /// <summary>A message decoded elsewhere (tests, replays); frames are copied, never kept.</summary>
        public void Handle(FipMessage m, double nowSeconds)
        {
            var frame = m as FrameMessage;
            if (frame != null)
            {
                HandleFrame(frame, false, nowSeconds);
                return;
            }
            lock (_lock)
            {
                MessagesReceived++;
                if (m is HelloMessage)
                {
                    Hello = (HelloMessage)m;
                    Convention = Hello.Convention;
                    if (Hello.Convention == Protocol.Model && Hello.RestOffsets != null)
                        for (int j = 0; j < Hello.RestOffsets.Length; j++) Hello.RestOffsets[j] = Hello.RestOffsets[j].ModelToUnity();
                    SetPerformers(Hello.Performers, Hello.Convention);
                }
                else if (m is PerformersMessage) SetPerformers(((PerformersMessage)m).Performers, ((PerformersMessage)m).Convention);
                else if (m is StatusMessage) _status[((StatusMessage)m).Performer] = (StatusMessage)m;
                else if (m is CalibrationMessage) _calibration[((CalibrationMessage)m).Performer] = (CalibrationMessage)m;
                else if (m is AckMessage)
                {
                    string c;
                    long? id = ((AckMessage)m).Id;
                    if (id.HasValue && _pendingConvention.TryGetValue(id.Value, out c))
                    {
                        Convention = c;
                        _pendingConvention.Remove(id.Value);
                    }
                }
                else if (m is ErrorMessage)
                {
                    LastServerError = (ErrorMessage)m;
                    var id = LastServerError.Id;
                    if (id.HasValue) _pendingConvention.Remove(id.Value);
                }
                else if (m is PongMessage)
                {
                    double sentS = ((PongMessage)m).TimeUs * 1e-6;
                    if (sentS > 0 && nowSeconds >= sentS) RoundTripMs = (nowSeconds - sentS) * 1000.0;
                }
                _events.Enqueue(m);
                while (_events.Count > MaxQueuedEvents) _events.Dequeue();
            }
        }

        void HandleFrame(FrameMessage frame, bool owned, double nowSeconds)
        {
            lock (_lock)
            {
                MessagesReceived++;
                // Our decoder's frame is converted in place; someone else's is left as it is.
                if (Convention == Protocol.Model)
                {
                    if (owned) frame.ModelToUnityInPlace();
                    else frame = frame.ModelToUnity();
                }
                BufferOf(frame.Performer).Push(frame, nowSeconds);
                ServerLatencyMs = frame.LatencyUs / 1000.0;
            }
            var handler = FrameReceived;   // frames are not queued as events: too many
            if (handler != null) handler(frame);
        }

        /// <summary>Queue a local event (e.g. a connection state change) for DrainEvents.</summary>
        public void Enqueue(FipMessage m)
        {
            lock (_lock)
            {
                _events.Enqueue(m);
                while (_events.Count > MaxQueuedEvents) _events.Dequeue();
            }
        }

        void SetPerformers(List<PerformerInfo> list, string convention)
        {
            // A performer the server no longer lists (removed, or a new hello without it) has
            // no pose from now on, even if its last frames are still within StaleSeconds.
            foreach (int id in _announcedIds)
            {
                bool kept = false;
                foreach (var p in list) if (p.Id == id) { kept = true; break; }
                PerformerBuffer gone;
                if (!kept && _buffers.TryGetValue(id, out gone)) gone.Clear();
            }
            _performers.Clear();
            foreach (var p in list)
            {
                // Rest offsets are kept in Unity's convention, whatever the message's.
                if (convention == Protocol.Model && p.RestOffsets != null)
                    for (int j = 0; j < p.RestOffsets.Length; j++) p.RestOffsets[j] = p.RestOffsets[j].ModelToUnity();
                _performers[p.Id] = p;
            }
            foreach (var p in list) BufferOf(p.Id);
            _announcedIds.Clear();
            _announcedIds.AddRange(_performers.Keys);
            _announcedIds.Sort();
        }

        PerformerBuffer BufferOf(int id)
        {
            PerformerBuffer b;
            if (!_buffers.TryGetValue(id, out b))
            {
                b = new PerformerBuffer(id, _delay) { StaleSeconds = _stale };
                _buffers[id] = b;
            }
            return b;
        }

        /// <summary>The buffer of a performer, created on first use (frames may come first).</summary>
        public PerformerBuffer Buffer(int performer) { lock (_lock) return BufferOf(performer); }

        /// <summary>Non-frame messages received since the last call, oldest first, in a new
        /// list. Per frame, prefer DrainEvents(list), which allocates nothing.</summary>
        public List<FipMessage> DrainEvents()
        {
            var list = new List<FipMessage>();
            DrainEvents(list);
            return list;
        }

        /// <summary>Move the queued events into `into` (cleared first), oldest first; returns
        /// how many. Reuse one list from Update: no garbage per frame.</summary>
        public int DrainEvents(List<FipMessage> into)
        {
            into.Clear();
            lock (_lock)
            {
                while (_events.Count > 0) into.Add(_events.Dequeue());
            }
            return into.Count;
        }

        /// <summary>The id of the index-th performer the server announced, in ascending id
        /// order; -1 past the end. Ids need not be contiguous (0, 3, 7 ...).</summary>
        public int PerformerIdAt(int index)
        {
            lock (_lock) return index >= 0 && index < _announcedIds.Count ? _announcedIds[index] : -1;
        }

        /// <summary>How many performers the server announced.</summary>
        public int PerformerCount { get { lock (_lock) return _announcedIds.Count; } }

        public List<PerformerInfo> Performers
        {
            get { lock (_lock) return new List<PerformerInfo>(_performers.Values); }
        }

        public PerformerInfo Performer(int id)
        {
            PerformerInfo p;
            lock (_lock) return _performers.TryGetValue(id, out p) ? p : null;
        }

        /// <summary>Ids with a buffer: every announced performer and any that sent frames.</summary>
        public List<int> PerformerIds
        {
            get
            {
                lock (_lock)
                {
                    var ids = new List<int>(_buffers.Keys);
                    ids.Sort();
                    return ids;
                }
            }
        }

        public StatusMessage Status(int performer)
        {
            StatusMessage s;
            lock (_lock) return _status.TryGetValue(performer, out s) ? s : null;
        }

        public CalibrationMessage Calibration(int performer)
        {
            CalibrationMessage c;
            lock (_lock) return _calibration.TryGetValue(performer, out c) ? c : null;
        }

        /// <summary>A performer's T-pose offsets (Unity convention): their own, else the
        /// hello's canonical ones. Shared: do not modify.</summary>
        public Vec3[] RestOffsets(int performer)
        {
            lock (_lock)
            {
                PerformerInfo p;
                if (_performers.TryGetValue(performer, out p) && p.RestOffsets != null) return p.RestOffsets;
                return Hello != null ? Hello.RestOffsets : null;
            }
        }
    }
}
