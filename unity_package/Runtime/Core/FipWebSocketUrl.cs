// FipWebSocketClient's URL checks, apart from the transport: what the inspector's field and
// Reconnect button go through, so a bad URL is a one-line reason, never an exception.
using System;

namespace FipBridge
{
    public partial class FipWebSocketClient
    {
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
    }
}
