// A `fip-bridge demo` that a live test starts on a port of its own (FIP_LIVE_DEMO, set by
// .ci/unity-tests.sh, is the command without --port), signals, kills and restarts.
using System;
using System.Diagnostics;
using System.Net;
using System.Net.Sockets;
using System.Threading;
using NUnit.Framework;

namespace FipBridge.Tests
{
    public sealed class DemoServer : IDisposable
    {
        Process _p;
        public readonly int Port;
        readonly string _command, _log;

        /// <param name="extra">more arguments, e.g. "--token SECRET"</param>
        public DemoServer(string command, int port, string log, string extra = "")
        {
            _command = command + (extra.Length > 0 ? " " + extra : "");
            Port = port;
            _log = log;
        }

        /// <summary>The FIP_LIVE_DEMO command, or the test is ignored.</summary>
        public static string Command()
        {
            string command = Environment.GetEnvironmentVariable("FIP_LIVE_DEMO");
            if (string.IsNullOrEmpty(command)) Assert.Ignore("FIP_LIVE_DEMO is not set (run .ci/unity-tests.sh)");
            return command;
        }

        public static string LogPath(string what)
        {
            return System.IO.Path.Combine(System.IO.Path.GetTempPath(), "fip-" + what + "-live-" + Process.GetCurrentProcess().Id + ".log");
        }

        public void Start()
        {
            // exec: the pid is the server's own, so the signals reach it.
            string sh = "exec " + _command + " --port " + Port + " >>'" + _log + "' 2>&1";
            _p = Process.Start(new ProcessStartInfo("/bin/sh", "-c \"" + sh.Replace("\"", "\\\"") + "\"") { UseShellExecute = false });
            var end = DateTime.UtcNow.AddSeconds(90);
            while (!Accepts(Port))
            {
                if (_p.HasExited) Assert.Fail("fip-bridge demo exited (" + _p.ExitCode + "); see " + _log);
                if (DateTime.UtcNow > end) Assert.Fail("fip-bridge demo did not listen within 90 s; see " + _log);
                Thread.Sleep(100);
            }
        }

        public void Signal(string signal)
        {
            using (Process k = Process.Start(new ProcessStartInfo("kill", "-" + signal + " " + _p.Id) { UseShellExecute = false }))
                k.WaitForExit();
        }

        public void Kill()
        {
            if (_p == null || _p.HasExited) return;
            Signal("CONT");   // a stopped process dies only once continued
            Signal("KILL");
            _p.WaitForExit(10000);
        }

        public void Dispose() { Kill(); }

        public static bool Accepts(int port)
        {
            try { using (var c = new TcpClient()) { c.Connect(IPAddress.Loopback, port); return true; } }
            catch (SocketException) { return false; }
        }

        public static int FreePort()
        {
            var l = new TcpListener(IPAddress.Loopback, 0);
            l.Start();
            int port = ((IPEndPoint)l.LocalEndpoint).Port;
            l.Stop();
            return port;
        }
    }
}
