// Connect errors against a real server (issue 26): a `fip-bridge demo --token` of this test's
// own (DemoServer). A missing or wrong token, a wrong path, a port nothing listens on: each
// must say so in LastError (what FipConnection logs and its inspector shows), with its
// ConnectFailure, never as the runtime's "Unable to connect to the remote server"; the right
// token connects. The token itself never appears in a message.
using System;
using System.Collections.Generic;
using System.Threading;
using NUnit.Framework;

namespace FipBridge.Tests
{
    [TestFixture]
    public class ConnectErrorLiveTests
    {
        const string Token = "s3cret-t0ken";
        DemoServer _server;

        [TestFixtureSetUp]
        public void StartServer()
        {
            if (string.IsNullOrEmpty(Environment.GetEnvironmentVariable("FIP_LIVE_DEMO"))) return;   // each test ignores itself
            _server = new DemoServer(DemoServer.Command(), DemoServer.FreePort(), DemoServer.LogPath("token"), "--token " + Token);
            _server.Start();
        }

        [TestFixtureTearDown]
        public void StopServer() { if (_server != null) _server.Dispose(); }

        string Url(string path, string query)
        {
            DemoServer.Command();
            return "ws://127.0.0.1:" + _server.Port + path + query;
        }

        /// <summary>Connect once (retries quietly) until a failure is diagnosed; its message.</summary>
        static FipClient Failing(string url, string token, ConnectFailure want, out string message)
        {
            var client = new FipClient(url, token);
            client.Socket.Backoff.InitialSeconds = 0.1;
            client.Start();
            var end = DateTime.UtcNow.AddSeconds(20);
            while (client.Socket.LastFailure != want)
            {
                if (DateTime.UtcNow > end) Assert.Fail("no " + want + " after 20 s; failure " + client.Socket.LastFailure + ", last error: " + client.Socket.LastError);
                Thread.Sleep(20);
            }
            message = client.Socket.LastError;
            return client;
        }

        static void Check(FipClient client, string message)
        {
            Console.WriteLine("connect error: " + message);
            Assert.That(message, Is.Not.StringContaining("Unable to connect"));
            Assert.That(message, Is.Not.StringContaining(Token));
            Assert.That(message.Contains("\n"), Is.False, "one line");
            Assert.That(client.Socket.Connects, Is.EqualTo(0));
            // What FipConnection logs: the state change carries the same words.
            Thread.Sleep(300);
            List<FipMessage> events = client.Session.DrainEvents();
            Assert.That(events.Exists(e => e is ConnectionMessage && ((ConnectionMessage)e).State == ConnectionState.WaitingToReconnect && ((ConnectionMessage)e).Reason == message), Is.True, "a ConnectionMessage with the reason");
        }

        [Test]
        public void AMissingTokenSaysTheServerRequiresOne()
        {
            string message;
            using (FipClient c = Failing(Url("/ws", ""), null, ConnectFailure.BadToken, out message))
            {
                StringAssert.Contains("requires a token (HTTP 401)", message);
                StringAssert.Contains("--token", message);
                Check(c, message);
            }
        }

        [Test]
        public void AWrongTokenSaysItWasRefused()
        {
            string message;
            using (FipClient c = Failing(Url("/ws", ""), "not-the-token", ConnectFailure.BadToken, out message))
            {
                StringAssert.Contains("refused the token (HTTP 401)", message);
                Check(c, message);
            }
        }

        [Test]
        public void AWrongPathNamesTheRightOne()
        {
            string message;
            using (FipClient c = Failing(Url("/socket", ""), Token, ConnectFailure.WrongPath, out message))
            {
                StringAssert.Contains("no WebSocket at '/socket' (HTTP 404)", message);
                StringAssert.Contains("ws://127.0.0.1:" + _server.Port + "/ws", message);
                Check(c, message);
            }
        }

        [Test]
        public void ARefusedPortSaysNothingListens()
        {
            DemoServer.Command();
            int port = DemoServer.FreePort();
            string message;
            using (FipClient c = Failing("ws://127.0.0.1:" + port + "/ws", null, ConnectFailure.Refused, out message))
            {
                StringAssert.Contains("nothing is listening on 127.0.0.1:" + port, message);
                Check(c, message);
            }
        }

        [Test]
        public void TheRightTokenConnects()
        {
            using (var client = new FipClient(Url("/ws", ""), Token))
            {
                client.Start();
                var end = DateTime.UtcNow.AddSeconds(20);
                while (client.Session.Hello == null)
                {
                    if (DateTime.UtcNow > end) Assert.Fail("no hello with the right token: " + client.Socket.LastError);
                    Thread.Sleep(20);
                }
                Assert.That(client.Socket.LastFailure, Is.EqualTo(ConnectFailure.None));
                Assert.That(client.Socket.LastError, Is.EqualTo(""));
                client.Stop();
            }
        }
    }
}
