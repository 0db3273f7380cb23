// The thin transport: System.Net.WebSockets.ClientWebSocket on a background thread, with
// reconnect and exponential backoff (servers restart; the avatar should resume by itself).
// It only moves whole binary messages; decoding and state live in FipSession.
// Liveness: TCP can take minutes to notice a dead peer (Wi-Fi drop, a suspended headset, a
// frozen server), so a watchdog aborts the connection when nothing has arrived for
// LivenessTimeoutSeconds (the server answers the heartbeat's pings, so even an idle server
// talks), and a connect attempt that hangs is given up after ConnectTimeoutSeconds. A failed
// connect is explained by HandshakeProbe (token, path, refused, unreachable) in LastError.
using System;
using System.Net.WebSockets;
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

    public class FipWebSocketClient : IDisposable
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

        /// <summary>Raised on the background thread with each whole binary message; the array
        /// is reused after the handler returns, so copy what you keep.</summary>
        public event Action<byte[], int> MessageReceived;
        /// <summary>Raised on the background thread after each (re)connect.</summary>
        public event Action Connected;
        /// <summary>Raised on a background thread every HeartbeatSeconds while connected.</summary>
        public event Action Heartbeat;
        /// <summary>Raised (on whichever thread changed it) with the new state and the reason
        /// (LastError, or "" when connected).</summary>
        public event Action<ConnectionState, string> StateChanged;

        volatile ConnectionState _state = ConnectionState.Stopped;
        volatile ClientWebSocket _ws;
        volatile string _lastError = "";
        volatile ConnectFailure _lastFailure = ConnectFailure.None;
        readonly SemaphoreSlim _sendLock = new SemaphoreSlim(1, 1);
        readonly Random _random = new Random();
        CancellationTokenSource _cts;
        Thread _thread;
        long _connects, _oversized, _textMessages, _livenessTimeouts;
        long _lastMessageTicks = System.Diagnostics.Stopwatch.GetTimestamp();

        /// <exception cref="ArgumentException">the URL is not a usable ws:// or wss:// URL
        /// (the message says why; see TryParseUrl)</exception>
        public FipWebSocketClient(string url, string token = null, int maxMessageBytes = Protocol.DefaultMaxServerMessageBytes)
        {
            Uri = WithToken(url, token);
            MaxMessageBytes = Math.Max(1024, maxMessageBytes);
        }

        /// <summary>Check a server URL without throwing: ws:// or wss://, a host, a port in
        /// 1..65535. error is a one-line reason (with an example of a good URL) or null.</summary>
        public static bool TryParseUrl(string url, out Uri uri, out string error)
        {
            uri = null;
            error = null;
            const string example = " (expected something like ws://192.168.1.20:8765/ws)";
            if (string.IsNullOrEmpty(url) || url.Trim().Length == 0) { error = "the server URL is empty" + example; return false; }
            url = url.Trim();
            if (!url.StartsWith("ws://", StringComparison.OrdinalIgnoreCase) && !url.StartsWith("wss://", StringComparison.OrdinalIgnoreCase))
            {
                error = "'" + url + "' must start with ws:// or wss://" + example;
                return false;
            }
            // Uri accepts ports above 65535 on some runtimes and throws on others: check first.
            int hostStart = url.IndexOf("//", StringComparison.Ordinal) + 2;
            int hostEnd = url.IndexOfAny(new[] { '/', '?', '#' }, hostStart);
            string authority = hostEnd < 0 ? url.Substring(hostStart) : url.Substring(hostStart, hostEnd - hostStart);
            int colon = authority.LastIndexOf(':');
            if (colon >= 0 && authority.IndexOf(']') < colon)
            {
                string port = authority.Substring(colon + 1);
                int p;
                if (!int.TryParse(port, System.Globalization.NumberStyles.None, System.Globalization.CultureInfo.InvariantCulture, out p) || p < 1 || p > 65535)
                {
                    error = "'" + url + "': port '" + port + "' is not a number from 1 to 65535" + example;
                    return false;
                }
            }
            Uri parsed;
            if (!Uri.TryCreate(url, UriKind.Absolute, out parsed) || string.IsNullOrEmpty(parsed.Host))
            {
                error = "'" + url + "' is not a valid URL" + example;
                return false;
            }
            uri = parsed;
            return true;
        }

        /// <summary>ws://host:port/ws plus ?token=... (escaped) when a token is given.</summary>
        /// <exception cref="ArgumentException">a bad URL (never UriFormatException)</exception>
        public static Uri WithToken(string url, string token)
        {
            Uri uri;
            string error;
            if (!TryParseUrl(url, out uri, out error)) throw new ArgumentException(error);
            if (string.IsNullOrEmpty(token)) return uri;
            var b = new UriBuilder(uri);
            string q = b.Query.TrimStart('?');
            b.Query = (q.Length > 0 ? q + "&" : "") + "token=" + Uri.EscapeDataString(token);
            return b.Uri;
        }

        public ConnectionState State { get { return _state; } }
        public string LastError { get { return _lastError; } }
        /// <summary>Why the last connect failed (HandshakeProbe); None once connected.</summary>
        public ConnectFailure LastFailure { get { return _lastFailure; } }
        /// <summary>Connections dropped because the server went silent.</summary>
        public long LivenessTimeouts { get { return Interlocked.Read(ref _livenessTimeouts); } }
        /// <summary>Seconds since the last message (or since connecting).</summary>
        public double SecondsSinceLastMessage
        {
            get { return (System.Diagnostics.Stopwatch.GetTimestamp() - Interlocked.Read(ref _lastMessageTicks)) / (double)System.Diagnostics.Stopwatch.Frequency; }
        }

        // Each Start begins a generation; a thread left over from an earlier one (Stop gave up
        // waiting for it, as Pause does after 0.5 s) must not overwrite the new one's state or socket.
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
        public long Connects { get { return Interlocked.Read(ref _connects); } }
        /// <summary>Messages over MaxMessageBytes: the connection was closed with 1009 and re-opened.</summary>
        public long OversizedMessages { get { return Interlocked.Read(ref _oversized); } }
        public long TextMessagesIgnored { get { return Interlocked.Read(ref _textMessages); } }

        public void Start()
        {
            if (_thread != null) return;
            _cts = new CancellationTokenSource();
            CancellationToken ct = _cts.Token;
            int gen = Interlocked.Increment(ref _generation);
            SetState(ConnectionState.Connecting, gen);   // at once, so State never reads Stopped after Start
            _thread = new Thread(() => Run(ct, gen)) { IsBackground = true, Name = "fip-bridge websocket" };
            _thread.Start();
        }

        /// <summary>Close the connection and wait (up to timeoutMs) for the thread to end.</summary>
        public void Stop(int timeoutMs = 2000)
        {
            if (_thread == null) return;
            ClientWebSocket ws = _ws;
            if (ws != null && ws.State == WebSocketState.Open)
            {
                try
                {
                    // On the pool, so no caller's synchronisation context (Unity's main
                    // thread) is captured while we block on it.
                    Task.Run(() => ws.CloseOutputAsync(WebSocketCloseStatus.NormalClosure, "bye", CancellationToken.None)).Wait(500);
                }
                catch (Exception) { }   // closing a dying socket: nothing left to do
            }
            _cts.Cancel();
            _thread.Join(timeoutMs);
            _thread = null;
            lock (_stateLock)
            {
                Interlocked.Increment(ref _generation);   // whatever the old thread still does is stale
                SetState(ConnectionState.Stopped);
            }
        }

        public void Dispose() { Stop(); }

        void Run(CancellationToken ct, int gen)
        {
            try { RunAsync(ct, gen).Wait(); }
            catch (AggregateException) { }   // cancelled while waiting: we are stopping
            SetState(ConnectionState.Stopped, gen);
        }

        async Task RunAsync(CancellationToken ct, int gen)
        {
            int attempt = 0;
            var buffer = new byte[MaxMessageBytes];
            while (!ct.IsCancellationRequested)
            {
                SetState(ConnectionState.Connecting, gen);
                using (var ws = new ClientWebSocket())
                using (var link = CancellationTokenSource.CreateLinkedTokenSource(ct))
                {
                    bool timedOut = false, dead = false, opened = false;
                    try
                    {
                        // Raced against a delay: mono's ConnectAsync ignores cancellation
                        // once the handshake is under way.
                        Task connect = ws.ConnectAsync(Uri, link.Token);
                        if (ConnectTimeoutSeconds > 0)
                        {
                            Task first = await Task.WhenAny(connect, Task.Delay(TimeSpan.FromSeconds(ConnectTimeoutSeconds), ct)).ConfigureAwait(false);
                            if (first != connect)
                            {
                                timedOut = !ct.IsCancellationRequested;
                                link.Cancel();
                                try { ws.Abort(); } catch (Exception) { }
                                Observe(connect);
                                throw new TimeoutException("connect timed out");
                            }
                        }
                        await connect.ConfigureAwait(false);
                        lock (_stateLock) { if (Current(gen)) _ws = ws; }
                        attempt = 0;
                        opened = true;
                        Touch();
                        Interlocked.Increment(ref _connects);
                        _lastError = "";
                        _lastFailure = ConnectFailure.None;
                        SetState(ConnectionState.Connected, gen);
                        var connected = Connected;
                        if (connected != null) connected();
                        Task watchdog = Watchdog(ws, link, () => dead = true);
                        try { await ReceiveLoop(ws, buffer, link.Token).ConfigureAwait(false); }
                        finally { link.Cancel(); await watchdog.ConfigureAwait(false); }
                    }
                    catch (Exception e)
                    {
                        if (ct.IsCancellationRequested) break;
                        string why = timedOut ? "connect timed out after " + ConnectTimeoutSeconds + " s (is the server running and reachable?)" : Describe(e);
                        if (!opened) why = Diagnosed(why);   // the runtime's words rarely say which of URL, token, server
                        if (!dead) _lastError = why;
                    }
                    finally
                    {
                        lock (_stateLock) { if (_ws == ws) _ws = null; }
                    }
                }
                if (ct.IsCancellationRequested) break;
                SetState(ConnectionState.WaitingToReconnect, gen);
                double delay;
                lock (_random) delay = Backoff.Delay(attempt++, _random.NextDouble());
                await Task.Delay(TimeSpan.FromSeconds(delay), ct).ConfigureAwait(false);
            }
        }

        /// <summary>Raise Heartbeat every HeartbeatSeconds; abort the socket when nothing has
        /// arrived for LivenessTimeoutSeconds. Ends when `link` is cancelled.</summary>
        async Task Watchdog(ClientWebSocket ws, CancellationTokenSource link, Action markDead)
        {
            double nextBeat = 0, elapsed = 0;
            const double step = 0.25;   // a Task.Delay per tick: 4 small allocations a second, off the frame path
            while (!link.IsCancellationRequested)
            {
                try { await Task.Delay(TimeSpan.FromSeconds(step), link.Token).ConfigureAwait(false); }
                catch (OperationCanceledException) { return; }
                elapsed += step;
                double timeout = LivenessTimeoutSeconds;
                double silent = SecondsSinceLastMessage;
                if (timeout > 0 && silent > timeout)
                {
                    Interlocked.Increment(ref _livenessTimeouts);
                    _lastError = string.Format(System.Globalization.CultureInfo.InvariantCulture,
                        "no message from the server for {0:F1} s: connection presumed dead, reconnecting", silent);
                    markDead();
                    link.Cancel();   // ends the pending receive...
                    try { ws.Abort(); } catch (Exception) { }   // ...and the socket
                    return;
                }
                if (HeartbeatSeconds > 0 && elapsed >= nextBeat)
                {
                    nextBeat = elapsed + HeartbeatSeconds;
                    var beat = Heartbeat;
                    if (beat != null)
                    {
                        try { beat(); }
                        catch (Exception e) { _lastError = "heartbeat: " + Describe(e); }
                    }
                }
            }
        }

        /// <summary>A failed connect, explained by HandshakeProbe (runtimeWords when it found
        /// nothing wrong: a failure that has passed, or one it cannot see).</summary>
        string Diagnosed(string runtimeWords)
        {
            ConnectDiagnosis d = HandshakeProbe.Diagnose(Uri, Math.Min(3.0, Math.Max(0.5, ConnectTimeoutSeconds)));
            _lastFailure = d.Message == null ? ConnectFailure.Other : d.Failure;
            return d.Message ?? runtimeWords;
        }

        /// <summary>Mark an abandoned task's eventual exception as seen.</summary>
        static void Observe(Task t)
        {
            t.ContinueWith(x => { var unused = x.Exception; }, TaskContinuationOptions.OnlyOnFaulted);
        }

        static string Describe(Exception e)
        {
            while (e.InnerException != null && (e is AggregateException || e is WebSocketException)) e = e.InnerException;
            return e.GetType().Name + ": " + e.Message;
        }

        async Task ReceiveLoop(ClientWebSocket ws, byte[] buffer, CancellationToken ct)
        {
            while (ws.State == WebSocketState.Open && !ct.IsCancellationRequested)
            {
                int count = 0;
                WebSocketReceiveResult r;
                do
                {
                    if (count == buffer.Length)
                    {
                        Interlocked.Increment(ref _oversized);
                        _lastError = "message larger than " + MaxMessageBytes + " bytes";
                        await ws.CloseOutputAsync(WebSocketCloseStatus.MessageTooBig, "too large", ct).ConfigureAwait(false);
                        return;
                    }
                    r = await ws.ReceiveAsync(new ArraySegment<byte>(buffer, count, buffer.Length - count), ct).ConfigureAwait(false);
                    if (r.MessageType == WebSocketMessageType.Close)
                    {
                        _lastError = "server closed: " + r.CloseStatus + " " + r.CloseStatusDescription;
                        return;
                    }
                    count += r.Count;
                    Touch();
                } while (!r.EndOfMessage);

                if (r.MessageType != WebSocketMessageType.Binary) { Interlocked.Increment(ref _textMessages); continue; }
                var handler = MessageReceived;
                if (handler != null) handler(buffer, count);
            }
        }

        /// <summary>Send one binary message; false when not connected or the send failed
        /// (the receive loop notices a dead socket and reconnects).</summary>
        public async Task<bool> SendAsync(byte[] data)
        {
            ClientWebSocket ws = _ws;
            if (ws == null || ws.State != WebSocketState.Open) return false;
            if (data.Length > Protocol.MaxClientMessageBytes) throw new ArgumentException("command exceeds the server's 64 KiB limit");
            await _sendLock.WaitAsync().ConfigureAwait(false);
            try
            {
                await ws.SendAsync(new ArraySegment<byte>(data), WebSocketMessageType.Binary, true, CancellationToken.None).ConfigureAwait(false);
                return true;
            }
            catch (Exception e)
            {
                _lastError = Describe(e);
                return false;
            }
            finally
            {
                _sendLock.Release();
            }
        }

        /// <summary>Fire-and-forget send from any thread (the main thread must not block).</summary>
        public void Send(byte[] data)
        {
            Task.Run(() => SendAsync(data)).ContinueWith(t => { if (t.IsFaulted) _lastError = Describe(t.Exception); });
        }
    }
}
