// The whole process's garbage per frame (issue 26): FipClient against a live server as a game
// uses it (the receive thread, the heartbeat, the watchdog; the main thread sampling and
// draining events at 90 Hz), run under mono's log profiler (mono --profile=log:alloc) by
// .ci/unity-tests.sh, which reads the bytes allocated by every thread between the warm-up and
// the end from the profile (mprof-report --time) and divides by the frames this prints.
// usage: mono --profile=log:alloc,output=P WholeProcess.exe URL SECONDS WARMUP_SECONDS
using System;
using System.Collections.Generic;
using System.Diagnostics;
using System.Threading;

namespace FipBridge.Tests
{
    public static class WholeProcess
    {
        public static int Main(string[] args)
        {
            string url = args[0];
            double seconds = double.Parse(args[1], System.Globalization.CultureInfo.InvariantCulture);
            double warmup = double.Parse(args[2], System.Globalization.CultureInfo.InvariantCulture);
            var clock = Stopwatch.StartNew();   // ~ the profiler's clock: both start with the process
            long frames = 0, atWarmup = -1;
            double from = 0, to = 0;   // printed after the window: printing allocates
            var local = new Quat[Protocol.NumJoints];
            var events = new List<FipMessage>(64);
            using (var client = new FipClient(url))
            {
                client.Session.FrameReceived += f => Interlocked.Increment(ref frames);
                client.Subscribe(null, Protocol.Unity, status: true);
                client.Start();
                double start = -1;
                while (true)
                {
                    double t = clock.Elapsed.TotalSeconds;
                    if (start < 0 && Interlocked.Read(ref frames) > 0) start = t;
                    if (start >= 0 && atWarmup < 0 && t >= start + warmup) { atWarmup = Interlocked.Read(ref frames); from = t; }
                    if (start >= 0 && t >= start + warmup + seconds) { to = t; break; }
                    if (start < 0 && t > 60) { Console.Error.WriteLine("no frames in 60 s: " + client.Socket.LastError); return 1; }
                    Vec3 root; bool hasRoot; FrameMessage newest;
                    client.Session.Buffer(Math.Max(0, client.Session.PerformerIdAt(0))).Sample(FipClient.Now, local, out root, out hasRoot, out newest);
                    client.Session.DrainEvents(events);
                    Thread.Sleep(11);
                }
                long inWindow = Interlocked.Read(ref frames) - atWarmup;
                Console.WriteLine("window {0:F3} {1:F3} frames {2}", from, to, inWindow);
                Console.WriteLine("reconnects {0} decode errors {1}", client.Socket.Connects - 1, client.Session.DecodeErrors);
                client.Stop();
            }
            return 0;
        }
    }
}
