// Why a connect failed, in words a person can act on: the messages for each HTTP status of a
// refused handshake and each socket error, which RawWebSocket reports from its own handshake
// (a 401 is read there, not guessed). Diagnose asks a server on a plain socket what it thinks
// of a URL (a GET without the Upgrade headers: fip-bridge checks path and token first, and
// answers 426 Upgrade Required when all is well, so no session is opened): the transport's
// fallback for a failure its handshake did not explain, and for tools.
using System;
using System.IO;
using System.Net;
using System.Net.Security;
using System.Net.Sockets;
using System.Text;

namespace FipBridge
{
    public enum ConnectFailure
    {
        None,
        /// <summary>The host name does not resolve (DNS).</summary>
        UnknownHost,
        /// <summary>No route to the host, or it never answered the TCP connect.</summary>
        Unreachable,
        /// <summary>The host answered, but nothing listens on the port.</summary>
        Refused,
        /// <summary>HTTP 401: the server has a --token and ours is missing or wrong.</summary>
        BadToken,
        /// <summary>HTTP 404: the server is there, the URL's path is not its WebSocket path.</summary>
        WrongPath,
        /// <summary>HTTP 403: the server refused our Origin.</summary>
        Forbidden,
        /// <summary>HTTP 503: the server has its maximum of clients.</summary>
        Busy,
        /// <summary>TCP connected, but no HTTP answer came (a frozen server).</summary>
        NoAnswer,
        /// <summary>Another answer (not fip-bridge, TLS trouble, another HTTP status).</summary>
        Other,
    }

    public struct ConnectDiagnosis
    {
        public ConnectFailure Failure;
        /// <summary>One line, naming what to change; null when the probe found nothing wrong.</summary>
        public string Message;
        /// <summary>The HTTP status the server answered (0: none).</summary>
        public int HttpStatus;
    }

    public static class HandshakeProbe
    {
        /// <summary>Ask the server at uri (ws:// or wss://, the token in its query) what it
        /// thinks of us; at most about timeoutS for the connect and again for the answer.</summary>
        public static ConnectDiagnosis Diagnose(Uri uri, double timeoutS)
        {
            string where = uri.Host + ":" + uri.Port;
            bool hasToken = uri.Query.IndexOf("token=", StringComparison.Ordinal) >= 0;
            int ms = (int)Math.Max(100, timeoutS * 1000);
            IPAddress[] addresses;
            try { addresses = Dns.GetHostAddresses(uri.DnsSafeHost); }
            catch (SocketException) { addresses = new IPAddress[0]; }
            if (addresses.Length == 0) return FromSocketError(SocketError.HostNotFound, where, uri.Port, uri.Host);

            SocketError connectError = SocketError.TimedOut;
            foreach (IPAddress address in addresses)
            {
                using (var socket = new Socket(address.AddressFamily, SocketType.Stream, ProtocolType.Tcp))
                {
                    connectError = TcpConnect(socket, new IPEndPoint(address, uri.Port), ms);
                    if (connectError != SocketError.Success) continue;
                    return Ask(socket, uri, where, hasToken, ms);
                }
            }
            return FromSocketError(connectError, where, uri.Port);
        }

        /// <summary>The message for a TCP connect (or name lookup: HostNotFound) that failed
        /// with this error.</summary>
        public static ConnectDiagnosis FromSocketError(SocketError error, string where, int port, string host = null)
        {
            switch (error)
            {
                case SocketError.HostNotFound:
                case SocketError.NoData:
                case SocketError.TryAgain:
                    return Of(ConnectFailure.UnknownHost, 0, "cannot find the host '" + (host ?? where) + "' (the name does not resolve): check the URL; a LAN address such as 192.168.1.20 avoids DNS");
                case SocketError.ConnectionRefused:
                    return Of(ConnectFailure.Refused, 0, "nothing is listening on " + where + " (connection refused): is fip-bridge running, and on port " + port + "? It prints its WebSocket URL when it starts");
                case SocketError.TimedOut:
                case SocketError.HostUnreachable:
                case SocketError.NetworkUnreachable:
                case SocketError.HostDown:
                    return Of(ConnectFailure.Unreachable, 0, "cannot reach " + where + " (" + (error == SocketError.TimedOut ? "no answer" : "no route to the host") + "): check the address, that this device is on the same network as the server, and that the server's firewall allows TCP port " + port);
                case SocketError.NetworkDown:
                    return Of(ConnectFailure.Unreachable, 0, "this device has no network (Wi-Fi off?); cannot reach " + where);
                default:
                    return Of(ConnectFailure.Other, 0, "cannot connect to " + where + " (" + error + ")");
            }
        }

        /// <summary>The message for the server's HTTP answer to the probe; Message null when
        /// the status says the handshake would be accepted (426, 101, 200).</summary>
        public static ConnectDiagnosis FromHttpStatus(int status, string path, string body, string where, bool hasToken)
        {
            string said = body == null ? "" : body.Trim();
            if (said.Length > 200) said = said.Substring(0, 200);
            switch (status)
            {
                case 401:
                    return Of(ConnectFailure.BadToken, status, hasToken
                        ? "the server refused the token (HTTP 401): set the Token to the server's --token exactly"
                        : "the server requires a token (HTTP 401): set the Token to the server's --token");
                case 404:
                    return Of(ConnectFailure.WrongPath, status, "wrong path: " + where + " has no WebSocket at '" + path + "' (HTTP 404); fip-bridge's is /ws, as in ws://" + where + "/ws");
                case 403:
                    return Of(ConnectFailure.Forbidden, status, "the server refused this client's origin (HTTP 403)" + (said.Length > 0 ? ": " + said : ""));
                case 503:
                    return Of(ConnectFailure.Busy, status, "the server has too many clients (HTTP 503); close some viewers or games");
                case 101:
                case 200:
                case 426:
                    return Of(ConnectFailure.None, status, null);
                default:
                    return Of(ConnectFailure.Other, status, "the server answered HTTP " + status + (said.Length > 0 ? ": " + said : "") + " (is this a fip-bridge server?)");
            }
        }

        static ConnectDiagnosis Of(ConnectFailure f, int status, string message)
        {
            return new ConnectDiagnosis { Failure = f, HttpStatus = status, Message = message };
        }

        /// <summary>A TCP connect within ``ms`` (the probe's and the client's own).</summary>
        internal static SocketError TcpConnect(Socket socket, EndPoint to, int ms)
        {
            if (ms <= 0) return SocketError.TimedOut;
            try
            {
                IAsyncResult r = socket.BeginConnect(to, null, null);
                if (!r.AsyncWaitHandle.WaitOne(ms)) return SocketError.TimedOut;
                socket.EndConnect(r);
                return SocketError.Success;
            }
            catch (SocketException e) { return e.SocketErrorCode; }
        }

        /// <summary>The answer's head and body: until the body's Content-Length, the end of
        /// the stream, 2 KB, or a timeout after part of it (what came is kept).</summary>
        static string ReadAnswer(Stream stream)
        {
            var got = new byte[2048];
            int n = 0;
            while (n < got.Length)
            {
                int r;
                try { r = stream.Read(got, n, got.Length - n); }
                catch (IOException) { if (n > 0) break; throw; }
                if (r <= 0) break;
                n += r;
                string text = Encoding.UTF8.GetString(got, 0, n);
                int end = text.IndexOf("\r\n\r\n", StringComparison.Ordinal);
                if (end < 0) continue;
                int length = ContentLength(text.Substring(0, end));
                if (length >= 0 && n >= end + 4 + length) break;
            }
            return Encoding.UTF8.GetString(got, 0, n);
        }

        static int ContentLength(string head)
        {
            int v;
            return int.TryParse(Header(head, "Content-Length") ?? "", out v) ? v : -1;
        }

        /// <summary>An HTTP response's status ("HTTP/1.1 401 ..." -> 401); 0 when not HTTP.</summary>
        public static int StatusOf(string head)
        {
            string[] first = head.Split(new[] { "\r\n" }, 2, StringSplitOptions.None)[0].Split(' ');
            int status;
            return first.Length >= 2 && first[0].StartsWith("HTTP/", StringComparison.Ordinal) && int.TryParse(first[1], out status) ? status : 0;
        }

        /// <summary>A header's value (name case-insensitive, trimmed), or null.</summary>
        public static string Header(string head, string name)
        {
            foreach (string line in head.Split(new[] { "\r\n" }, StringSplitOptions.None))
            {
                int colon = line.IndexOf(':');
                if (colon > 0 && line.Substring(0, colon).Trim().Equals(name, StringComparison.OrdinalIgnoreCase)) return line.Substring(colon + 1).Trim();
            }
            return null;
        }

        static ConnectDiagnosis Ask(Socket socket, Uri uri, string where, bool hasToken, int ms)
        {
            string head;
            try
            {
                socket.ReceiveTimeout = ms;
                socket.SendTimeout = ms;
                Stream stream = new NetworkStream(socket, false);
                if (uri.Scheme == "wss")
                {
                    var tls = new SslStream(stream, false);
                    tls.AuthenticateAsClient(uri.Host);
                    stream = tls;
                }
                string request = "GET " + uri.PathAndQuery + " HTTP/1.1\r\nHost: " + uri.Authority + "\r\nUser-Agent: fip-bridge-unity probe\r\nConnection: close\r\n\r\n";
                byte[] bytes = Encoding.ASCII.GetBytes(request);
                stream.Write(bytes, 0, bytes.Length);
                head = ReadAnswer(stream);
            }
            catch (IOException) { head = ""; }                // timed out or reset before an answer
            catch (SocketException) { head = ""; }
            catch (System.Security.Authentication.AuthenticationException e)
            {
                return Of(ConnectFailure.Other, 0, "TLS with " + where + " failed (" + e.Message + "): for wss:// the server needs a certificate this device trusts");
            }
            if (head.Length == 0)
                return Of(ConnectFailure.NoAnswer, 0, where + " accepted the connection but sent no answer within " + (ms / 1000.0).ToString("0.#", System.Globalization.CultureInfo.InvariantCulture) + " s (the server frozen or overloaded?)");
            int status = StatusOf(head);
            if (status <= 0) return Of(ConnectFailure.Other, 0, where + " answered, but not in HTTP: is it a fip-bridge server (the viewer's port)?");
            int bodyAt = head.IndexOf("\r\n\r\n", StringComparison.Ordinal);
            return FromHttpStatus(status, uri.AbsolutePath, bodyAt < 0 ? "" : head.Substring(bodyAt + 4), where, hasToken);
        }
    }
}
