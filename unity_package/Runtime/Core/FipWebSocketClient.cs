// The thin transport: RawWebSocket (RFC 6455 on a plain Socket) read by a dedicated thread
// into reused buffers, with reconnect and exponential backoff (servers restart; the avatar
// should resume by itself). It only moves whole binary messages; decoding and state live in
// FipSession. No per-frame garbage on any thread: the receive thread blocks in Socket.Receive,
// the watchdog thread waits on an event (Stop ends the wait); no tasks, timers or cancellation
// registrations per message.
// Liveness: TCP can take minutes to notice a dead peer (Wi-Fi drop, a suspended headset, a
// frozen server), so the watchdog aborts the connection when nothing has arrived for
// LivenessTimeoutSeconds (the server answers the heartbeat's pings, so even an idle server
// talks), and a connect that hangs is given up after ConnectTimeoutSeconds. A failed connect
// says why in LastError / LastFailure (token, path, refused, unreachable: HandshakeProbe).
using System;
using System.Threading;
using System.Threading.Tasks;

namespace FipBridge
{
    public enum ConnectionState { Stopped, Connecting, Connected, WaitingToReconnect }

    /// <summary>Reconnect delays: initial * factor^attempt, capped, with +-jitter so many
    /// clients do not reconnect in lock-step.</summary>
    public class Backoff
    {
        public double InitialSeconds = 0.25;
        public double Factor = 2.0;
        public double MaxSeconds = 8.0;
        public double Jitter = 0.2;

        /// <summary>Delay before reconnect attempt number `attempt` (0-based); random01 in [0, 1).</summary>
        public double Delay(int attempt, double random01)
        {
            double d = InitialSeconds * Math.Pow(Factor, Math.Min(Math.Max(attempt, 0), 30));
            d = Math.Min(d, MaxSeconds);
            return d * (1.0 + Jitter * (2.0 * random01 - 1.0));
        }
    }

    public partial class FipWebSocketClient : IDisposable
    {
        public readonly Uri Uri;
        public readonly int MaxMessageBytes;
        public readonly Backoff Backoff = new Backoff();
        /// <summary>No message for this long: the connection is presumed dead, aborted and
        /// re-opened with the backoff. 0 turns the watchdog off.</summary>
        public double LivenessTimeoutSeconds = 3.0;
        /// <summary>A connect (TCP + WebSocket handshake) that takes longer is abandoned.</summary>
        public double ConnectTimeoutSeconds = 5.0;
        /// <summary>While connected, Heartbeat is raised this often (FipClient sends a ping).</summary>
        public double HeartbeatSeconds = 1.0;

        /// <summary>Raised on the receive thread with each whole binary message; the array
        /// is reused after the handler returns, so copy what you keep.</summary>
        public event Action<byte[], int> MessageReceived;
        /// <summary>Raised on the receive thread after each (re)connect.</summary>
        public event Action Connected;
        /// <summary>Raised on the watchdog thread every HeartbeatSeconds while connected.</summary>
        public event Action Heartbeat;
        /// <summary>Raised (on whichever thread changed it) with the new state and the reason
        /// (LastError, or "" when connected).</summary>
        public event Action<ConnectionState, string> StateChanged;

        volatile ConnectionState _state = ConnectionState.Stopped;
        volatile RawWebSocket _ws;
        volatile string _lastError = "";
        volatile ConnectFailure _lastFailure = ConnectFailure.None;
        volatile bool _stopping;
        readonly Random _random = new Random();
        readonly ManualResetEvent _stopSignal = new ManualResetEvent(false);   // Stop wakes both threads at once
        Thread _thread, _watchdog;
        long _connects, _oversized, _textMessages, _livenessTimeouts;
        long _lastMessageTicks = System.Diagnostics.Stopwatch.GetTimestamp();

        /// <exception cref="ArgumentException">the URL is not a usable ws:// or wss:// URL
        /// (the message says why; see TryParseUrl)</exception>
        public FipWebSocketClient(string url, string token = null, int maxMessageBytes = Protocol.DefaultMaxServerMessageBytes)
        {
            Uri = WithToken(url, token);
            MaxMessageBytes = Math.Max(1024, maxMessageBytes);
        }

        public ConnectionState State { get { return _state; } }
        public string LastError { get { return _lastError; } }
        /// <summary>Why the last connect failed; None once connected.</summary>
        public ConnectFailure LastFailure { get { return _lastFailure; } }
        /// <summary>Connections dropped because the server went silent.</summary>
        public long LivenessTimeouts { get { return Interlocked.Read(ref _livenessTimeouts); } }
        /// <summary>Seconds since the last message (or since connecting).</summary>
        public double SecondsSinceLastMessage
        {
            get { return (System.Diagnostics.Stopwatch.GetTimestamp() - Interlocked.Read(ref _lastMessageTicks)) / (double)System.Diagnostics.Stopwatch.Frequency; }
        }
        public long Connects { get { return Interlocked.Read(ref _connects); } }
        /// <summary>Messages over MaxMessageBytes: the connection was closed with 1009 and re-opened.</summary>
        public long OversizedMessages { get { return Interlocked.Read(ref _oversized); } }
        public long TextMessagesIgnored { get { return Interlocked.Read(ref _textMessages); } }

        // Each Start begins a generation; threads left over from an earlier one (Stop gave up
        // waiting for them, as Pause does after 0.5 s) must not overwrite the new one's state or socket.
        int _generation;
        readonly object _stateLock = new object();

        bool Current(int gen) { return Volatile.Read(ref _generation) == gen; }

        void SetState(ConnectionState s, int gen)
        {
            lock (_stateLock)
            {
                if (!Current(gen)) return;
                SetState(s);
            }
        }

        void SetState(ConnectionState s)
        {
            if (_state == s) return;
            _state = s;
            var handler = StateChanged;
            if (handler != null) handler(s, s == ConnectionState.Connected ? "" : _lastError);
        }

        void Touch() { Interlocked.Exchange(ref _lastMessageTicks, System.Diagnostics.Stopwatch.GetTimestamp()); }

        public void Start()
        {
            if (_thread != null) return;
            _stopping = false;
            _stopSignal.Reset();
            int gen = Interlocked.Increment(ref _generation);
            SetState(ConnectionState.Connecting, gen);   // at once, so State never reads Stopped after Start
            _thread = new Thread(() => Run(gen)) { IsBackground = true, Name = "fip-bridge websocket" };
            _watchdog = new Thread(() => Watchdog(gen)) { IsBackground = true, Name = "fip-bridge watchdog" };
            _thread.Start();
            _watchdog.Start();
        }

        /// <summary>Close the connection (a close frame, then the socket) and wait up to
        /// timeoutMs for the threads to end.</summary>
        public void Stop(int timeoutMs = 2000)
        {
            if (_thread == null) return;
            _stopping = true;
            RawWebSocket ws = _ws;
            if (ws != null)
            {
                ws.SendClose(1000, "bye");
                ws.Abort();   // the receive thread's blocked read ends now
            }
            _stopSignal.Set();
            var clock = System.Diagnostics.Stopwatch.StartNew();
            _thread.Join(timeoutMs);
            _watchdog.Join(Math.Max(0, timeoutMs - (int)clock.ElapsedMilliseconds));
            _thread = _watchdog = null;
            lock (_stateLock)
            {
                Interlocked.Increment(ref _generation);   // whatever the old threads still do is stale
                SetState(ConnectionState.Stopped);
            }
        }

        public void Dispose() { Stop(); }

        void Run(int gen)
        {
            int attempt = 0;
            var buffers = new WebSocketBuffers(MaxMessageBytes);   // this thread's, for all its reconnects
            while (!_stopping && Current(gen))
            {
                SetState(ConnectionState.Connecting, gen);
                RawWebSocket ws = null;
                bool opened = false;
                try
                {
                    ws = RawWebSocket.Connect(Uri, ConnectTimeoutSeconds, buffers);
                    lock (_stateLock)
                    {
                        if (!Current(gen) || _stopping) { ws.Dispose(); break; }
                        _ws = ws;
                    }
                    opened = true;
                    attempt = 0;
                    Touch();
                    Interlocked.Increment(ref _connects);
                    _lastError = "";
                    _lastFailure = ConnectFailure.None;
                    SetState(ConnectionState.Connected, gen);
                    var connected = Connected;
                    if (connected != null) connected();
                    ReceiveLoop(ws);
                }
                catch (ConnectException e)
                {
                    _lastFailure = e.Diagnosis.Failure;
                    _lastError = e.Diagnosis.Message;
                }
                catch (Exception e)
                {
                    // A dropped link (reset, end of stream, aborted by the watchdog, which set
                    // LastError first) or, before connecting, something the handshake did not explain.
                    if (_stopping) break;
                    if (!opened) _lastError = Diagnosed(Describe(e));
                    else if (ws == null || !_dead) _lastError = Describe(e);
                }
                finally
                {
                    lock (_stateLock) { if (_ws == ws) _ws = null; }
                    if (ws != null) ws.Dispose();
                    _dead = false;
                }
                if (_stopping || !Current(gen)) break;
                SetState(ConnectionState.WaitingToReconnect, gen);
                double delay;
                lock (_random) delay = Backoff.Delay(attempt++, _random.NextDouble());
                _stopSignal.WaitOne(TimeSpan.FromSeconds(delay));
            }
            SetState(ConnectionState.Stopped, gen);
        }

        volatile bool _dead;   // the watchdog aborted this connection (LastError says so)

        void ReceiveLoop(RawWebSocket ws)
        {
            while (true)
            {
                ReceiveResult r = ws.Receive();
                Touch();
                switch (r)
                {
                    case ReceiveResult.Binary:
                        var handler = MessageReceived;
                        if (handler != null) handler(ws.Message, ws.MessageLength);
                        break;
                    case ReceiveResult.Text:
                        Interlocked.Increment(ref _textMessages);
                        break;
                    case ReceiveResult.Closed:
                        _lastError = "server closed: " + ws.CloseStatus + (ws.CloseReason.Length > 0 ? " " + ws.CloseReason : "");
                        return;
                    case ReceiveResult.TooBig:
                        Interlocked.Increment(ref _oversized);
                        _lastError = "message larger than " + MaxMessageBytes + " bytes";
                        ws.SendClose(1009, "too large");
                        return;
                }
            }
        }

        /// <summary>Every 0.25 s: raise Heartbeat every HeartbeatSeconds while connected, and
        /// abort the socket when nothing has arrived for LivenessTimeoutSeconds.</summary>
        void Watchdog(int gen)
        {
            double sinceBeat = double.MaxValue;
            const int stepMs = 250;
            while (!_stopping && Current(gen))
            {
                if (_stopSignal.WaitOne(stepMs)) continue;   // Stop: the loop condition ends it
                RawWebSocket ws = _ws;
                if (ws == null || _state != ConnectionState.Connected) { sinceBeat = double.MaxValue; continue; }
                double timeout = LivenessTimeoutSeconds;
                double silent = SecondsSinceLastMessage;
                if (timeout > 0 && silent > timeout && !_dead)
                {
                    Interlocked.Increment(ref _livenessTimeouts);
                    _lastError = string.Format(System.Globalization.CultureInfo.InvariantCulture,
                        "no message from the server for {0:F1} s: connection presumed dead, reconnecting", silent);
                    _dead = true;
                    ws.Abort();   // the receive thread's read throws; it reconnects
                    continue;
                }
                sinceBeat += stepMs / 1000.0;
                if (HeartbeatSeconds > 0 && sinceBeat >= HeartbeatSeconds)
                {
                    sinceBeat = 0;
                    var beat = Heartbeat;
                    if (beat != null)
                    {
                        try { beat(); }
                        catch (Exception e) { _lastError = "heartbeat: " + Describe(e); }
                    }
                }
            }
        }

        /// <summary>A failed connect that was not a ConnectException, explained by
        /// HandshakeProbe (runtimeWords when it found nothing wrong).</summary>
        string Diagnosed(string runtimeWords)
        {
            ConnectDiagnosis d = HandshakeProbe.Diagnose(Uri, Math.Min(3.0, Math.Max(0.5, ConnectTimeoutSeconds)));
            _lastFailure = d.Message == null ? ConnectFailure.Other : d.Failure;
            return d.Message ?? runtimeWords;
        }

        static string Describe(Exception e)
        {
            while (e.InnerException != null && (e is AggregateException || e is System.IO.IOException)) e = e.InnerException;
            return e.GetType().Name + ": " + e.Message;
        }

        /// <summary>Send one binary message now, on the caller's thread; false when not
        /// connected or the send failed (the receive loop notices a dead socket and reconnects).</summary>
        public bool SendNow(byte[] data)
        {
            if (data.Length > Protocol.MaxClientMessageBytes) throw new ArgumentException("command exceeds the server's 64 KiB limit");
            RawWebSocket ws = _ws;
            if (ws == null || _state != ConnectionState.Connected) return false;
            try
            {
                ws.Send(data, 0, data.Length);
                return true;
            }
            catch (Exception e)
            {
                _lastError = Describe(e);
                return false;
            }
        }

        /// <summary>SendNow on the thread pool (kept for callers that await it).</summary>
        public Task<bool> SendAsync(byte[] data) { return Task.Run(() => SendNow(data)); }

        /// <summary>Fire-and-forget send from any thread: the main thread never waits on the socket.</summary>
        public void Send(byte[] data)
        {
            if (data.Length > Protocol.MaxClientMessageBytes) throw new ArgumentException("command exceeds the server's 64 KiB limit");
            ThreadPool.QueueUserWorkItem(d => SendNow((byte[])d), data);
        }
    }
}
