// A small RFC 6455 client on a plain Socket, for one dedicated receive thread (the model is
// keijiro's OscJack receive loop): blocking reads into one reused buffer, messages assembled
// into a second, so receiving allocates nothing per message. ClientWebSocket on mono
// allocated about 1.9 KB per frame (tasks, cancellation registrations, I/O jobs).
// What it does: the opening handshake (its HTTP status read, so a 401 or 404 is reported as
// such), unmasked server frames, masked client frames, ping -> pong, the close handshake,
// fragmented messages, a size cap (MaxMessageBytes: the caller closes with 1009), wss:// over
// SslStream. No extensions are offered (fip-bridge runs without compression).
// Thread use: Receive from one thread; Send, SendClose and Abort from any.
using System;
using System.IO;
using System.Net;
using System.Net.Security;
using System.Net.Sockets;
using System.Security.Cryptography;
using System.Text;

namespace FipBridge
{
    /// <summary>A connect that failed, with what to tell the person (HandshakeProbe's words).</summary>
    public class ConnectException : Exception
    {
        public readonly ConnectDiagnosis Diagnosis;
        public ConnectException(ConnectDiagnosis d) : base(d.Message) { Diagnosis = d; }
    }

    public enum ReceiveResult { Binary, Text, Control, Closed, TooBig }

    /// <summary>A connection's buffers, made once and reused by each reconnect (a 1 MiB cap
    /// would otherwise cost 2 MiB of garbage per connect). One connection at a time.</summary>
    public sealed class WebSocketBuffers
    {
        public readonly byte[] In, Message, Out;
        public WebSocketBuffers(int maxMessageBytes)
        {
            Message = new byte[maxMessageBytes];
            In = new byte[maxMessageBytes + 14];   // one whole frame of the largest message fits
            Out = new byte[14 + Protocol.MaxClientMessageBytes];
        }
    }

    public sealed class RawWebSocket : IDisposable
    {
        const string Guid = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11";
        readonly Socket _socket;
        readonly Stream _tls;                 // null for ws://
        readonly byte[] _in;                  // received bytes not yet parsed: [_start, _end)
        int _start, _end;
        readonly byte[] _message;             // the message being assembled
        int _messageLength;
        bool _fragmented, _fragmentedText;
        readonly object _sendLock = new object();
        readonly byte[] _out;
        readonly byte[] _mask = new byte[4];
        readonly RandomNumberGenerator _rng = RandomNumberGenerator.Create();
        volatile bool _closeSent;

        /// <summary>The last whole data message: Message[0 .. MessageLength).</summary>
        public byte[] Message { get { return _message; } }
        public int MessageLength { get { return _messageLength; } }
        public int CloseStatus { get; private set; }
        public string CloseReason { get; private set; }

        RawWebSocket(Socket socket, Stream tls, WebSocketBuffers b)
        {
            _socket = socket;
            _tls = tls;
            _message = b.Message;
            _in = b.In;
            _out = b.Out;
        }

        /// <summary>Open ws:// or wss:// (the token in the query): TCP, TLS, the handshake, all
        /// within timeoutS. Throws ConnectException with the reason.</summary>
        public static RawWebSocket Connect(Uri uri, double timeoutS, int maxMessageBytes)
        {
            return Connect(uri, timeoutS, new WebSocketBuffers(maxMessageBytes));
        }

        /// <summary>As above, in buffers of the caller's (reused across reconnects).</summary>
        public static RawWebSocket Connect(Uri uri, double timeoutS, WebSocketBuffers buffers)
        {
            string where = uri.Host + ":" + uri.Port;
            int ms = (int)Math.Max(100, timeoutS * 1000);
            var clock = System.Diagnostics.Stopwatch.StartNew();
            IPAddress[] addresses;
            try { addresses = Dns.GetHostAddresses(uri.DnsSafeHost); }
            catch (SocketException) { addresses = new IPAddress[0]; }
            if (addresses.Length == 0) throw new ConnectException(HandshakeProbe.FromSocketError(SocketError.HostNotFound, where, uri.Port, uri.Host));
            SocketError error = SocketError.TimedOut;
            foreach (IPAddress address in addresses)
            {
                var socket = new Socket(address.AddressFamily, SocketType.Stream, ProtocolType.Tcp) { NoDelay = true };
                error = HandshakeProbe.TcpConnect(socket, new IPEndPoint(address, uri.Port), ms - (int)clock.ElapsedMilliseconds);
                if (error != SocketError.Success) { socket.Close(); continue; }
                try { return Handshake(socket, uri, where, Math.Max(100, ms - (int)clock.ElapsedMilliseconds), buffers); }
                catch (Exception) { socket.Close(); throw; }
            }
            throw new ConnectException(HandshakeProbe.FromSocketError(error, where, uri.Port, uri.Host));
        }

        static RawWebSocket Handshake(Socket socket, Uri uri, string where, int ms, WebSocketBuffers buffers)
        {
            Stream tls = null;
            socket.ReceiveTimeout = ms;
            socket.SendTimeout = ms;
            var keyBytes = new byte[16];
            using (var rng = RandomNumberGenerator.Create()) rng.GetBytes(keyBytes);
            string key = Convert.ToBase64String(keyBytes);
            string request = "GET " + uri.PathAndQuery + " HTTP/1.1\r\nHost: " + where + "\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n" +
                             "Sec-WebSocket-Key: " + key + "\r\nSec-WebSocket-Version: 13\r\nUser-Agent: fip-bridge-unity\r\n\r\n";
            RawWebSocket ws;
            string head;
            try
            {
                if (uri.Scheme == "wss")
                {
                    var ssl = new SslStream(new NetworkStream(socket, false), false);
                    ssl.AuthenticateAsClient(uri.DnsSafeHost);
                    tls = ssl;
                }
                ws = new RawWebSocket(socket, tls, buffers);
                ws.Write(Encoding.ASCII.GetBytes(request));
                head = ws.ReadHead();
            }
            catch (System.Security.Authentication.AuthenticationException e)
            {
                throw new ConnectException(new ConnectDiagnosis { Failure = ConnectFailure.Other, Message = "TLS with " + where + " failed (" + e.Message + "): for wss:// the server needs a certificate this device trusts" });
            }
            catch (Exception e) when (e is IOException || e is SocketException || e is TimeoutException)
            {
                throw new ConnectException(new ConnectDiagnosis { Failure = ConnectFailure.NoAnswer, Message = where + " accepted the connection but did not complete the WebSocket handshake within " + (ms / 1000.0).ToString("0.#", System.Globalization.CultureInfo.InvariantCulture) + " s (the server frozen or overloaded?)" });
            }
            int status = HandshakeProbe.StatusOf(head);
            if (status != 101)
            {
                ConnectDiagnosis d = status > 0 ? HandshakeProbe.FromHttpStatus(status, uri.AbsolutePath, ws.ReadBody(head), where, uri.Query.Contains("token="))
                                               : new ConnectDiagnosis { Failure = ConnectFailure.Other, Message = where + " answered, but not in HTTP: is it a fip-bridge server?" };
                if (d.Message == null) d.Message = where + " answered HTTP " + status + " to the WebSocket handshake";
                throw new ConnectException(d);
            }
            string want;
            using (var sha = SHA1.Create()) want = Convert.ToBase64String(sha.ComputeHash(Encoding.ASCII.GetBytes(key + Guid)));
            if (HandshakeProbe.Header(head, "Sec-WebSocket-Accept") != want)
                throw new ConnectException(new ConnectDiagnosis { Failure = ConnectFailure.Other, Message = where + " answered the handshake with a wrong Sec-WebSocket-Accept: not a WebSocket server?" });
            socket.ReceiveTimeout = 0;   // from here the watchdog decides when silence is death
            socket.SendTimeout = 1000;   // a command or close never blocks a caller for long
            return ws;
        }

        void Write(byte[] b) { Write(b, 0, b.Length); }

        void Write(byte[] b, int offset, int count)
        {
            if (_tls != null) { _tls.Write(b, offset, count); return; }
            while (count > 0)
            {
                int n = _socket.Send(b, offset, count, SocketFlags.None);
                offset += n;
                count -= n;
            }
        }

        /// <summary>Read more bytes into _in; false at the end of the stream.</summary>
        bool Fill()
        {
            if (_start > 0 && (_start == _end || _end == _in.Length))
            {
                Buffer.BlockCopy(_in, _start, _in, 0, _end - _start);   // keep the unparsed tail at the front
                _end -= _start;
                _start = 0;
            }
            int n = _tls != null ? _tls.Read(_in, _end, _in.Length - _end) : _socket.Receive(_in, _end, _in.Length - _end, SocketFlags.None);
            if (n <= 0) return false;
            _end += n;
            return true;
        }

        /// <summary>The response head (up to the blank line); what follows stays in _in (the
        /// server may send its first message in the same packet).</summary>
        string ReadHead()
        {
            while (true)
            {
                int end = IndexOfBlankLine();
                if (end >= 0)
                {
                    string head = Encoding.ASCII.GetString(_in, _start, end - _start);
                    _start = end + 4;
                    return head;
                }
                if (_end - _start >= 16384 || !Fill()) return Encoding.ASCII.GetString(_in, _start, _end - _start);
            }
        }

        int IndexOfBlankLine()
        {
            for (int i = _start; i + 3 < _end; i++)
                if (_in[i] == '\r' && _in[i + 1] == '\n' && _in[i + 2] == '\r' && _in[i + 3] == '\n') return i;
            return -1;
        }

        /// <summary>A refused handshake's body (its Content-Length, at most 2 KB; the server
        /// closes after it), for the message.</summary>
        string ReadBody(string head)
        {
            int length;
            if (!int.TryParse(HandshakeProbe.Header(head, "Content-Length") ?? "", out length)) length = 512;
            length = Math.Min(length, 2048);
            try { while (_end - _start < length && Fill()) { } }
            catch (Exception e) when (e is IOException || e is SocketException) { }
            return Encoding.UTF8.GetString(_in, _start, Math.Min(length, _end - _start));
        }

        /// <summary>Block until a whole data message (Message, MessageLength), a control frame
        /// (handled: ping answered), the server's close (answered; CloseStatus) or a message
        /// over the cap. Throws IOException / SocketException / ObjectDisposedException when
        /// the connection breaks or Abort is called.</summary>
        public ReceiveResult Receive()
        {
            while (true)
            {
                int avail = _end - _start;
                if (avail >= 2)
                {
                    int b0 = _in[_start], b1 = _in[_start + 1];
                    int header = 2;
                    long length = b1 & 0x7F;
                    if (length == 126) header = 4;
                    else if (length == 127) header = 10;
                    if (avail >= header)
                    {
                        if (header == 4) length = (_in[_start + 2] << 8) | _in[_start + 3];
                        else if (header == 10) { length = 0; for (int i = 2; i < 10; i++) length = (length << 8) | _in[_start + i]; }
                        if ((b1 & 0x80) != 0 || (b0 & 0x70) != 0) throw new IOException("protocol error: a masked or extended frame from the server");
                        if (length > _in.Length - header || (_fragmented ? _messageLength : 0) + length > _message.Length) return ReceiveResult.TooBig;
                        if (avail >= header + length)
                        {
                            int payload = _start + header, n = (int)length;
                            _start += header + n;
                            ReceiveResult? r = Frame(b0 & 0x0F, (b0 & 0x80) != 0, payload, n);
                            if (r.HasValue) return r.Value;
                            continue;
                        }
                    }
                }
                if (!Fill()) throw new IOException("the server closed the connection without a close frame");
            }
        }

        /// <summary>One whole frame; a result when the caller should hear of it.</summary>
        ReceiveResult? Frame(int opcode, bool fin, int payload, int n)
        {
            switch (opcode)
            {
                case 0x0:   // continuation
                case 0x1:   // text
                case 0x2:   // binary
                    if (opcode == 0 && !_fragmented) throw new IOException("protocol error: a continuation without a start");
                    if (opcode != 0 && _fragmented) throw new IOException("protocol error: a new message inside a fragmented one");
                    if (opcode != 0) { _messageLength = 0; _fragmentedText = opcode == 0x1; }
                    Buffer.BlockCopy(_in, payload, _message, _messageLength, n);
                    _messageLength += n;
                    _fragmented = !fin;
                    if (!fin) return null;
                    return _fragmentedText ? ReceiveResult.Text : ReceiveResult.Binary;
                case 0x8:   // close: answer with the same status, then the caller drops the socket
                    CloseStatus = n >= 2 ? (_in[payload] << 8) | _in[payload + 1] : 1005;
                    CloseReason = n > 2 ? Encoding.UTF8.GetString(_in, payload + 2, n - 2) : "";
                    SendClose(CloseStatus == 1005 ? 1000 : CloseStatus, "");
                    return ReceiveResult.Closed;
                case 0x9:   // ping: pong with its payload
                    SendFrame(0xA, _in, payload, n);
                    return ReceiveResult.Control;
                case 0xA:
                    return ReceiveResult.Control;
                default:
                    throw new IOException("protocol error: opcode " + opcode);
            }
        }

        /// <summary>One binary message (at most the server's 64 KiB), masked as a client must.</summary>
        public void Send(byte[] data, int offset, int count) { SendFrame(0x2, data, offset, count); }

        /// <summary>The closing handshake's first half; errors are ignored (the socket may be dying).</summary>
        public void SendClose(int status, string reason)
        {
            if (_closeSent) return;
            _closeSent = true;
            byte[] r = Encoding.UTF8.GetBytes(reason ?? "");
            var payload = new byte[2 + Math.Min(r.Length, 123)];
            payload[0] = (byte)(status >> 8);
            payload[1] = (byte)status;
            Array.Copy(r, 0, payload, 2, payload.Length - 2);
            try { SendFrame(0x8, payload, 0, payload.Length); }
            catch (Exception e) when (e is IOException || e is SocketException || e is ObjectDisposedException) { }
        }

        void SendFrame(int opcode, byte[] data, int offset, int count)
        {
            if (count > Protocol.MaxClientMessageBytes) throw new ArgumentException("a message over the server's 64 KiB limit");
            lock (_sendLock)
            {
                int h = 2;
                _out[0] = (byte)(0x80 | opcode);
                if (count < 126) _out[1] = (byte)(0x80 | count);
                else { _out[1] = 0x80 | 126; _out[2] = (byte)(count >> 8); _out[3] = (byte)count; h = 4; }
                _rng.GetBytes(_mask);
                Buffer.BlockCopy(_mask, 0, _out, h, 4);
                h += 4;
                for (int i = 0; i < count; i++) _out[h + i] = (byte)(data[offset + i] ^ _mask[i & 3]);
                Write(_out, 0, h + count);
            }
        }

        /// <summary>Close the socket now: a blocked Receive throws, Send fails.</summary>
        public void Abort()
        {
            try { _socket.Close(); } catch (Exception) { }
            if (_tls != null) try { _tls.Dispose(); } catch (Exception) { }
        }

        public void Dispose()
        {
            Abort();
            _rng.Dispose();
        }
    }
}
