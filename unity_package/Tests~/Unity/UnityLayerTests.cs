// The thin MonoBehaviours, run against the UnityEngine stubs (no Unity here): what they do
// with a bad URL, after a domain reload, on pause and resume, and their execution order.
// Unity's own message methods (OnEnable, Update, LateUpdate, OnApplicationPause) are private,
// so they are invoked by reflection as Unity invokes them. A domain reload is simulated the
// way Unity leaves a component after "Recompile and Continue Playing": plain-object fields
// (the client, the retargeter) null, serializable private fields kept, [NonSerialized] reset.
using System;
using System.Reflection;
using FipBridge.Unity;
using NUnit.Framework;
using UnityEngine;

namespace FipBridge.Tests.UnityLayer
{
    [TestFixture]
    public class UnityLayerTests
    {
        const BindingFlags Private = BindingFlags.Instance | BindingFlags.NonPublic;

        static void Call(object o, string method, params object[] args)
        {
            MethodInfo m = o.GetType().GetMethod(method, Private | BindingFlags.Public);
            Assert.That(m, Is.Not.Null, method);
            m.Invoke(o, args);
        }

        static void SetField(object o, string field, object value)
        {
            FieldInfo f = o.GetType().GetField(field, Private);
            Assert.That(f, Is.Not.Null, field);
            f.SetValue(o, value);
        }

        static string LastLog()
        {
            lock (UnityEngine.Debug.Logged) return UnityEngine.Debug.Logged.Count == 0 ? "" : UnityEngine.Debug.Logged[UnityEngine.Debug.Logged.Count - 1];
        }

        /// <summary>A port nothing listens on: connecting is refused at once, retried quietly.</summary>
        static string RefusedUrl()
        {
            var l = new System.Net.Sockets.TcpListener(System.Net.IPAddress.Loopback, 0);
            l.Start();
            int port = ((System.Net.IPEndPoint)l.LocalEndpoint).Port;
            l.Stop();
            return "ws://127.0.0.1:" + port + "/ws";
        }

        [Test]
        public void AvatarsRunBeforeDefaultOrderScriptsAndVrm()
        {
            var avatar = (DefaultExecutionOrder)Attribute.GetCustomAttribute(typeof(FipAvatar), typeof(DefaultExecutionOrder));
            var connection = (DefaultExecutionOrder)Attribute.GetCustomAttribute(typeof(FipConnection), typeof(DefaultExecutionOrder));
            Assert.That(avatar, Is.Not.Null, "FipAvatar has no [DefaultExecutionOrder]");
            Assert.That(connection, Is.Not.Null, "FipConnection has no [DefaultExecutionOrder]");
            Assert.That(avatar.order, Is.EqualTo(FipAvatar.ExecutionOrder));
            // Before scripts at the default order 0 (VRM 0.x VRMSpringBone, most IK) and VRM 1.0
            // (Vrm10Instance 11000, FastSpringBoneService 11010); connection before avatars.
            Assert.That(avatar.order, Is.LessThan(0));
            Assert.That(connection.order, Is.LessThan(avatar.order));
        }

        [TestCase("")]
        [TestCase("127.0.0.1:8765")]
        [TestCase("ws://127.0.0.1:99999/ws")]
        public void ABadUrlIsLoggedNotThrown(string url)
        {
            var c = new FipConnection { url = url };
            c.name = "Rig";
            Assert.DoesNotThrow(() => Call(c, "OnEnable"));   // connectOnEnable
            StringAssert.StartsWith("Error: FIP Bridge: ", LastLog());
            StringAssert.Contains("Rig's FipConnection", LastLog());
            Assert.DoesNotThrow(() => c.Connect());            // the inspector's Reconnect button
            Assert.That(c.Client, Is.Null);
            Assert.That(c.State, Is.EqualTo(ConnectionState.Stopped));
            StringAssert.Contains("ws://192.168.1.20:8765/ws", c.LastError);
            Assert.DoesNotThrow(() => Call(c, "Update"));      // and no retry loop of errors
            Assert.That(c.Client, Is.Null);
            Call(c, "OnDisable");
        }

        [Test]
        public void TheConnectionComesBackAfterADomainReload()
        {
            var c = new FipConnection { url = RefusedUrl() };
            c.Connect();
            FipClient before = c.Client;
            Assert.That(before, Is.Not.Null);
            before.Stop();
            SetField(c, "_client", null);   // what the reload leaves
            Call(c, "Update");
            Assert.That(c.Client, Is.Not.Null.And.Not.SameAs(before));
            c.Disconnect();
            Call(c, "Update");
            Assert.That(c.Client, Is.Null, "a deliberate Disconnect must stay disconnected");
        }

        [Test]
        public void PauseClosesAndResumeReopens()
        {
            var c = new FipConnection { url = RefusedUrl() };
            c.Connect();
            Call(c, "OnApplicationPause", true);
            Assert.That(c.Paused, Is.True);
            Assert.That(c.State, Is.EqualTo(ConnectionState.Stopped));
            Call(c, "OnApplicationPause", false);
            Assert.That(c.Paused, Is.False);
            Assert.That(c.State, Is.Not.EqualTo(ConnectionState.Stopped));
            c.disconnectWhilePaused = false;
            Call(c, "OnApplicationPause", true);
            Assert.That(c.Paused, Is.False, "disconnectWhilePaused off");
            c.Disconnect();
        }

        [Test]
        public void TheAvatarSetsItselfUpAgainAfterADomainReload()
        {
            // The stub Animator is not Humanoid, so Setup warns: the warning shows Setup ran
            // from LateUpdate, which is what a reloaded avatar (Start not called again) needs.
            var a = new FipAvatar();
            a.name = "Robot";
            lock (UnityEngine.Debug.Logged) UnityEngine.Debug.Logged.Clear();
            Call(a, "LateUpdate");
            StringAssert.Contains("Robot needs an Animator with a Humanoid avatar", LastLog());
            Assert.That(a.useUnscaledTime, Is.True, "smoothing must not stop at timeScale 0 by default");
        }

        [Test]
        public void SmoothingKeepsItsTimeStepWhileTheGameIsPaused()
        {
            // timeScale 0 makes deltaTime 0, and FipMath.SmoothingWeight(tau, 0) is 0: a smoothed
            // avatar would freeze. Unscaled time (the default) keeps the real step.
            var a = new FipAvatar();
            try
            {
                Time.unscaledDeltaTimeForTests = 1f / 60;
                Time.timeScale = 0f;
                Assert.That(a.SmoothingDeltaTime, Is.EqualTo(1f / 60));
                Assert.That(FipMath.SmoothingWeight(0.1, a.SmoothingDeltaTime), Is.GreaterThan(0.1));
                a.useUnscaledTime = false;
                Assert.That(a.SmoothingDeltaTime, Is.EqualTo(0f));
                Assert.That(FipMath.SmoothingWeight(0.1, a.SmoothingDeltaTime), Is.EqualTo(0.0));
            }
            finally
            {
                Time.timeScale = 1f;
                Time.unscaledDeltaTimeForTests = 0f;
            }
        }

        [Test]
        public void TheInspectorsErrorSaysNothingListens()
        {
            var c = new FipConnection { url = RefusedUrl() };
            c.Connect();
            try
            {
                var end = DateTime.UtcNow.AddSeconds(10);
                while (c.LastFailure != ConnectFailure.Refused)
                {
                    if (DateTime.UtcNow > end) Assert.Fail("no Refused after 10 s: " + c.LastError);
                    System.Threading.Thread.Sleep(20);
                }
                StringAssert.StartsWith("nothing is listening on 127.0.0.1:", c.LastError);
            }
            finally { c.Disconnect(); }
            Assert.That(c.LastFailure, Is.EqualTo(ConnectFailure.None), "no client, no failure");
        }

        [Test]
        public void TheWebGlGuardSaysWhy()
        {
            // The guard itself is compiled with UNITY_WEBGL by .ci/unity-tests.sh; its message:
            StringAssert.Contains("WebGL", FipConnection.WebGLMessage);
            StringAssert.Contains("not supported", FipConnection.WebGLMessage);
        }
    }
}
