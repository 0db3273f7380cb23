// Connect errors without a fip-bridge server (issue 26): the messages for each HTTP status and
// socket error, and real sockets for an unknown host name and a host with no route. The
// token, wrong-path and refused-port cases run against the real server (ConnectErrorLiveTests).
using System;
using System.Net.Sockets;
using System.Threading;
using NUnit.Framework;

namespace FipBridge.Tests
{
    [TestFixture]
    public class ConnectErrorTests
    {
        [Test]
        public void EachAnswerGetsItsOwnMessage()
        {
            ConnectDiagnosis d = HandshakeProbe.FromHttpStatus(401, "/ws", "a valid ?token= is required\n", "pc:8765", true);
            Assert.That(d.Failure, Is.EqualTo(ConnectFailure.BadToken));
            StringAssert.Contains("refused the token (HTTP 401)", d.Message);
            StringAssert.Contains("requires a token", HandshakeProbe.FromHttpStatus(401, "/ws", "", "pc:8765", false).Message);
            d = HandshakeProbe.FromHttpStatus(404, "/wss", "Not Found", "pc:8765", false);
            Assert.That(d.Failure, Is.EqualTo(ConnectFailure.WrongPath));
            StringAssert.Contains("'/wss'", d.Message);
            StringAssert.Contains("ws://pc:8765/ws", d.Message);
            Assert.That(HandshakeProbe.FromHttpStatus(403, "/ws", "this origin may not connect; see --allow-origin\n", "pc:8765", false).Message,
                        Is.EqualTo("the server refused this client's origin (HTTP 403): this origin may not connect; see --allow-origin"));
            Assert.That(HandshakeProbe.FromHttpStatus(503, "/ws", "", "pc:8765", false).Failure, Is.EqualTo(ConnectFailure.Busy));
            Assert.That(HandshakeProbe.FromHttpStatus(500, "/ws", "boom", "pc:8765", false).Message, Is.EqualTo("the server answered HTTP 500: boom (is this a fip-bridge server?)"));
            // 426 Upgrade Required is what an acceptable request without Upgrade headers gets.
            d = HandshakeProbe.FromHttpStatus(426, "/ws", "", "pc:8765", true);
            Assert.That(d.Failure, Is.EqualTo(ConnectFailure.None));
            Assert.That(d.Message, Is.Null);

            d = HandshakeProbe.FromSocketError(SocketError.ConnectionRefused, "pc:8765", 8765);
            Assert.That(d.Failure, Is.EqualTo(ConnectFailure.Refused));
            StringAssert.StartsWith("nothing is listening on pc:8765", d.Message);
            foreach (SocketError e in new[] { SocketError.TimedOut, SocketError.HostUnreachable, SocketError.NetworkUnreachable })
            {
                d = HandshakeProbe.FromSocketError(e, "pc:8765", 8765);
                Assert.That(d.Failure, Is.EqualTo(ConnectFailure.Unreachable), e.ToString());
                StringAssert.StartsWith("cannot reach pc:8765", d.Message);
                StringAssert.Contains("firewall allows TCP port 8765", d.Message);
            }
        }

        static string FailureOf(string url, ConnectFailure want)
        {
            using (var socket = new FipWebSocketClient(url))
            {
                socket.ConnectTimeoutSeconds = 1.0;
                socket.Backoff.InitialSeconds = 0.05;
                socket.Start();
                var end = DateTime.UtcNow.AddSeconds(15);
                while (socket.LastFailure != want)
                {
                    if (DateTime.UtcNow > end) Assert.Fail("no " + want + " after 15 s; failure " + socket.LastFailure + ", last error: " + socket.LastError);
                    Thread.Sleep(20);
                }
                Console.WriteLine("connect error: " + socket.LastError);
                return socket.LastError;
            }
        }

        [Test]
        public void AnUnknownHostNameSaysSo()
        {
            // .invalid never resolves (RFC 6761).
            StringAssert.StartsWith("cannot find the host 'no-such-host.invalid'", FailureOf("ws://no-such-host.invalid:8765/ws", ConnectFailure.UnknownHost));
        }

        [Test]
        public void AnUnreachableHostSaysSo()
        {
            // 2001:db8::/32 is for documentation: never routed, so "no route" (or, with an IPv6
            // default route, no answer: the same failure).
            StringAssert.StartsWith("cannot reach [2001:db8::1]:8765", FailureOf("ws://[2001:db8::1]:8765/ws", ConnectFailure.Unreachable));
        }
    }
}
