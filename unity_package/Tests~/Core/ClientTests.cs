// The client's edges that need no fip-bridge server: URL validation (the inspector's field
// and Reconnect button must never throw), a connect that hangs (a real TCP listener that
// never answers the handshake, as a frozen server's kernel does), performer ids as the
// server reports them, rest offsets in the model convention, events into a reused list.
using System;
using System.Collections.Generic;
using System.Net;
using System.Net.Sockets;
using System.Threading;
using NUnit.Framework;

namespace FipBridge.Tests
{
    [TestFixture]
    public class ClientTests
    {
        [TestCase("", "empty")]
        [TestCase("   ", "empty")]
        [TestCase("127.0.0.1:8765", "must start with ws://")]
        [TestCase("http://127.0.0.1:8765/ws", "must start with ws://")]
        [TestCase("ws://127.0.0.1:99999/ws", "port '99999'")]
        [TestCase("ws://127.0.0.1:0/ws", "port '0'")]
        [TestCase("ws://127.0.0.1:87a5/ws", "port '87a5'")]
        [TestCase("ws://", "not a valid URL")]
        [TestCase("ws://exa mple/ws", "not a valid URL")]
        public void BadUrlsGiveAOneLineReasonAndNeverThrowUriFormatException(string url, string reason)
        {
            Uri uri;
            string error;
            Assert.That(FipWebSocketClient.TryParseUrl(url, out uri, out error), Is.False);
            Assert.That(uri, Is.Null);
            StringAssert.Contains(reason, error);
            StringAssert.Contains("ws://192.168.1.20:8765/ws", error, "an example of a good URL");
            Assert.That(error.Contains("\n"), Is.False);
            // The constructor (what FipConnection used to call unguarded) throws ArgumentException only.
            var e = Assert.Throws<ArgumentException>(() => new FipClient(url));
            Assert.That(e.Message, Is.EqualTo(error));
        }

        [TestCase("ws://127.0.0.1:8765/ws")]
        [TestCase("wss://mocap.example.org/ws")]
        [TestCase("ws://[::1]:8765/ws")]
        [TestCase("  ws://192.168.1.20:8765/ws  ")]
        [TestCase("WS://LOCALHOST:1/ws")]
        public void GoodUrlsParse(string url)
        {
            Uri uri;
            string error;
            Assert.That(FipWebSocketClient.TryParseUrl(url, out uri, out error), Is.True, error);
            Assert.That(error, Is.Null);
            Assert.That(uri.Scheme, Is.EqualTo(url.Trim().StartsWith("wss", StringComparison.OrdinalIgnoreCase) ? "wss" : "ws"));
        }

        [Test]
        public void TheTokenIsEscapedIntoTheQuery()
        {
            Uri u = FipWebSocketClient.WithToken("ws://127.0.0.1:8765/ws", "a b&c");
            Assert.That(u.Query, Is.EqualTo("?token=a%20b%26c"));
        }

        [Test]
        public void AConnectThatHangsIsAbandonedAndRetried()
        {
            // A listener that accepts TCP but never answers the WebSocket handshake, like the
            // kernel of a SIGSTOPped server: without a connect timeout the client waits forever.
            var listener = new TcpListener(IPAddress.Loopback, 0);
            listener.Start();
            var accepted = new List<TcpClient>();
            try
            {
                int port = ((IPEndPoint)listener.LocalEndpoint).Port;
                using (var socket = new FipWebSocketClient("ws://127.0.0.1:" + port + "/ws"))
                {
                    socket.ConnectTimeoutSeconds = 0.5;
                    socket.Backoff.InitialSeconds = 0.05;
                    socket.Backoff.MaxSeconds = 0.1;
                    var states = new List<ConnectionState>();
                    socket.StateChanged += (s, why) => { lock (states) states.Add(s); };
                    socket.Start();
                    var end = DateTime.UtcNow.AddSeconds(10);
                    while (socket.LastFailure != ConnectFailure.NoAnswer || CountOf(states, ConnectionState.Connecting) < 2)
                    {
                        while (listener.Pending()) accepted.Add(listener.AcceptTcpClient());
                        if (DateTime.UtcNow > end) Assert.Fail("no connect timeout after 10 s; last error: " + socket.LastError);
                        Thread.Sleep(20);
                    }
                    Assert.That(socket.Connects, Is.EqualTo(0));
                    StringAssert.Contains("accepted the connection but did not complete the WebSocket handshake", socket.LastError);
                    Assert.That(CountOf(states, ConnectionState.WaitingToReconnect), Is.GreaterThanOrEqualTo(1));
                    socket.Stop();
                    Assert.That(socket.State, Is.EqualTo(ConnectionState.Stopped));
                }
            }
            finally
            {
                foreach (var c in accepted) c.Close();
                listener.Stop();
            }
        }

        static int CountOf(List<ConnectionState> states, ConnectionState s)
        {
            lock (states) return states.FindAll(x => x == s).Count;
        }

        static byte[] PerformersMessage(string convention, params int[] ids)
        {
            var m = new PerformersMessage { Convention = convention };
            foreach (int id in ids)
            {
                var offsets = new Vec3[24];
                for (int j = 0; j < 24; j++) offsets[j] = new Vec3(0.1 * (j % 3) - 0.1, 0.9 - 0.01 * j, 0.02);
                m.Performers.Add(new PerformerInfo { Id = id, Name = "p" + id, RestOffsets = offsets, Measurements = new Measurements { Sex = 0, Height = 1.7, Arm = 0.5, Leg = 0.8 } });
            }
            return ProtocolEncoder.Encode(m);
        }

        [Test]
        public void PerformersAreBoundByTheIdsTheServerReports()
        {
            var s = new FipSession();
            byte[] b = PerformersMessage(Protocol.Unity, 7, 3);
            s.Receive(b, b.Length, 0);
            Assert.That(s.PerformerCount, Is.EqualTo(2));
            Assert.That(new[] { s.PerformerIdAt(0), s.PerformerIdAt(1), s.PerformerIdAt(2), s.PerformerIdAt(-1) }, Is.EqualTo(new[] { 3, 7, -1, -1 }));
            b = PerformersMessage(Protocol.Unity, 12);
            s.Receive(b, b.Length, 1);
            Assert.That(s.PerformerIdAt(0), Is.EqualTo(12));
            Assert.That(s.PerformerCount, Is.EqualTo(1));
        }

        [Test]
        public void RestOffsetsAreKeptInUnitysConvention()
        {
            var s = new FipSession();
            byte[] unity = PerformersMessage(Protocol.Unity, 0), model = PerformersMessage(Protocol.Model, 1);
            s.Receive(unity, unity.Length, 0);
            Vec3 u = s.RestOffsets(0)[1];
            s.Receive(model, model.Length, 0);
            Vec3 m = s.RestOffsets(1)[1];
            Assert.That(m.X, Is.EqualTo(-u.X).Within(1e-6));
            Assert.That(m.Y, Is.EqualTo(u.Y).Within(1e-6));
        }

        [Test]
        public void EventsDrainIntoAReusedList()
        {
            var s = new FipSession();
            var list = new List<FipMessage> { new AckMessage() };   // stale content is cleared
            byte[] ack = ProtocolEncoder.Encode(new AckMessage { Id = 5, Request = "calibrate" });
            s.Receive(ack, ack.Length, 0);
            s.Enqueue(new ConnectionMessage { State = ConnectionState.Connected });
            Assert.That(s.DrainEvents(list), Is.EqualTo(2));
            Assert.That(((AckMessage)list[0]).Id, Is.EqualTo(5));
            Assert.That(list[1], Is.TypeOf<ConnectionMessage>());
            Assert.That(s.DrainEvents(list), Is.EqualTo(0));
            Assert.That(list, Is.Empty);
        }
    }
}
