// The per-message readers of ProtocolDecoder: one function per message type, reading keys
// in whatever order they come; `seen` flags mark the keys a message cannot do without.
using System;
using System.Collections.Generic;

namespace FipBridge
{
    public static partial class ProtocolDecoder
    {
        static PerformerInfo Performer(Fields f)
        {
            var p = new PerformerInfo();
            int n = f.Map();
            bool hasId = false;
            for (int i = 0; i < n; i++)
            {
                switch (f.NextKey())
                {
                    case "id": p.Id = f.Int(); hasId = true; break;
                    case "name": p.Name = f.StrOrNil() ?? ""; break;
                    case "measurements": p.Measurements = MeasurementsOf(f, false); break;
                    case "calibrated": p.Calibrated = f.Bool(); break;
                    case "rest_offsets": p.RestOffsets = f.Vecs(); break;
                    default: f.R.Skip(); break;
                }
            }
            if (!hasId) throw Missing("performer", "id");
            return p;
        }

        static List<PerformerInfo> PerformerList(Fields f)
        {
            int n = f.Array();
            var list = new List<PerformerInfo>(n);
            for (int i = 0; i < n; i++) list.Add(Performer(f));
            return list;
        }

        // ---- one reader per message; `seen` bits mark required keys ----

        static FipMessage Hello(Fields f, int n)
        {
            var m = new HelloMessage();
            for (int i = 0; i < n; i++)
            {
                switch (f.NextKey())
                {
                    case "protocol": m.ProtocolVersion = f.Int(); break;
                    case "server": m.Server = f.StrOrNil() ?? ""; break;
                    case "fps": m.Fps = f.Num(); break;
                    case "convention": m.Convention = Convention(f); break;
                    case "joints": m.Joints = f.Strs(false); break;
                    case "humanoid_bones": m.HumanoidBones = f.Strs(true); break;
                    case "parents":
                    {
                        int k = f.Array();
                        m.Parents = new int[k];
                        for (int j = 0; j < k; j++) m.Parents[j] = f.Int();
                        break;
                    }
                    case "sites": m.Sites = f.Strs(false); break;
                    case "rest_offsets": m.RestOffsets = f.Vecs(); break;
                    case "performers": m.Performers = PerformerList(f); break;
                    default: f.R.Skip(); break;
                }
            }
            return m;
        }

        static FipMessage Frame(Fields f, int n)
        {
            FrameMessage m = f.Reuse ?? new FrameMessage();
            m.ResetKeepingStorage();
            int seen = 0;
            for (int i = 0; i < n; i++)
            {
                switch (f.NextKey())
                {
                    case "performer": m.Performer = f.Int(); seen |= 1; break;
                    case "seq": m.Seq = f.Long(); seen |= 2; break;
                    case "t_us": m.TimeUs = f.Long(); break;
                    case "rotations": f.Rotations(m.Rotations); seen |= 4; break;
                    case "root_position":
                        m.HasRootPosition = !f.R.TryReadNil();
                        if (m.HasRootPosition) m.RootPosition = f.Vec();
                        break;
                    case "flags": m.Flags = f.Int(); break;
                    case "latency_us": m.LatencyUs = f.Long(); break;
                    case "positions":
                    {
                        if (f.Array() != 3 * Protocol.NumJoints) throw new ProtocolException(Protocol.BadMessage, "'positions' needs 72 numbers");
                        Vec3[] p = m.PositionStorage();
                        for (int j = 0; j < Protocol.NumJoints; j++) p[j] = new Vec3(f.Num(), f.Num(), f.Num());
                        m.Positions = p;
                        break;
                    }
                    default: f.R.Skip(); break;
                }
            }
            if ((seen & 1) == 0) throw Missing("frame", "performer");
            if ((seen & 2) == 0) throw Missing("frame", "seq");
            if ((seen & 4) == 0) throw Missing("frame", "rotations");
            return m;
        }

        static FipMessage Status(Fields f, int n)
        {
            var m = new StatusMessage();
            bool hasPerformer = false;
            for (int i = 0; i < n; i++)
            {
                switch (f.NextKey())
                {
                    case "performer": m.Performer = f.Int(); hasPerformer = true; break;
                    case "fps": m.Fps = f.Num(); break;
                    case "latency_ms": m.LatencyMs = f.Num(); break;
                    case "degraded": m.Degraded = f.Bool(); break;
                    case "sites":
                    {
                        int k = f.Array();
                        for (int j = 0; j < k; j++) m.Sites.Add(Site(f));
                        break;
                    }
                    case "calibration":
                    {
                        int k = f.Map();
                        for (int j = 0; j < k; j++)
                        {
                            string key = f.NextKey();
                            if (key == "state") m.CalibrationState = f.Str();
                            else if (key == "remaining_s") m.CalibrationRemainingS = f.Num();
                            else f.R.Skip();
                        }
                        break;
                    }
                    default: f.R.Skip(); break;
                }
            }
            if (!hasPerformer) throw Missing("status", "performer");
            return m;
        }

        static SiteStatus Site(Fields f)
        {
            var s = new SiteStatus();
            int n = f.Map();
            for (int i = 0; i < n; i++)
            {
                switch (f.NextKey())
                {
                    case "site": s.Site = f.Str(); break;
                    case "state": s.State = f.Str(); break;
                    case "rate_hz": s.RateHz = f.Num(); break;
                    case "acc": s.Acc = f.Num(); break;
                    default: f.R.Skip(); break;
                }
            }
            return s;
        }

        static FipMessage Calibration(Fields f, int n)
        {
            var m = new CalibrationMessage();
            bool hasPerformer = false;
            for (int i = 0; i < n; i++)
            {
                switch (f.NextKey())
                {
                    case "performer": m.Performer = f.Int(); hasPerformer = true; break;
                    case "state": m.State = f.Str(); break;
                    case "remaining_s": m.RemainingS = f.Num(); break;
                    case "message": m.Message = f.StrOrNil() ?? ""; break;
                    default: f.R.Skip(); break;
                }
            }
            if (!hasPerformer) throw Missing("calibration", "performer");
            return m;
        }

        static FipMessage PerformersMsg(Fields f, int n)
        {
            var m = new PerformersMessage();
            for (int i = 0; i < n; i++)
            {
                string key = f.NextKey();
                if (key == "performers") m.Performers = PerformerList(f);
                else if (key == "convention") m.Convention = Convention(f);
                else f.R.Skip();
            }
            return m;
        }

        static FipMessage Ack(Fields f, int n)
        {
            var m = new AckMessage();
            for (int i = 0; i < n; i++)
            {
                switch (f.NextKey())
                {
                    case "id": m.Id = f.LongOrNil(); break;
                    case "request": m.Request = f.Str(); break;
                    default: f.R.Skip(); break;
                }
            }
            return m;
        }

        static FipMessage Error(Fields f, int n)
        {
            var m = new ErrorMessage();
            for (int i = 0; i < n; i++)
            {
                switch (f.NextKey())
                {
                    case "code": m.Code = f.Str(); break;
                    case "message": m.Message = f.StrOrNil() ?? ""; break;
                    case "id": m.Id = f.LongOrNil(); break;
                    default: f.R.Skip(); break;
                }
            }
            return m;
        }

        static FipMessage Pong(Fields f, int n)
        {
            var m = new PongMessage();
            for (int i = 0; i < n; i++)
            {
                switch (f.NextKey())
                {
                    case "t_us": m.TimeUs = f.Long(); break;
                    case "server_t_us": m.ServerTimeUs = f.Long(); break;
                    default: f.R.Skip(); break;
                }
            }
            return m;
        }

        // Commands: the id key is common to all (Scan has checked it); CommandKey reads it.
        static bool CommandKey(Fields f, string key, FipCommand c)
        {
            if (key != "id") return false;
            c.Id = f.LongOrNil();
            return true;
        }

        static FipMessage Subscribe(Fields f, int n)
        {
            var m = new SubscribeCommand();
            for (int i = 0; i < n; i++)
            {
                string key = f.NextKey();
                if (CommandKey(f, key, m)) continue;
                switch (key)
                {
                    case "performers":
                        if (f.R.TryReadNil()) { m.Performers = null; break; }
                        int k = f.Array();
                        if (k > Protocol.MaxSubscribed) throw f.Invalid("at most " + Protocol.MaxSubscribed + " performers");
                        var ids = new List<int>(k);
                        for (int j = 0; j < k; j++)
                        {
                            int p = PerformerId(f);
                            if (!ids.Contains(p)) ids.Add(p);   // unique, in order, as the server keeps them
                        }
                        m.Performers = ids.ToArray();
                        break;
                    case "convention": m.Convention = Convention(f); break;
                    case "status": m.Status = f.Bool(); break;
                    case "positions": m.Positions = f.Bool(); break;
                    default: f.R.Skip(); break;
                }
            }
            return m;
        }

        static FipMessage Calibrate(Fields f, int n)
        {
            var m = new CalibrateCommand();
            bool hasPerformer = false;
            for (int i = 0; i < n; i++)
            {
                string key = f.NextKey();
                if (CommandKey(f, key, m)) continue;
                switch (key)
                {
                    case "performer": m.Performer = PerformerId(f); hasPerformer = true; break;
                    case "pose":
                        m.Pose = f.Str();
                        if (m.Pose != "tpose" && m.Pose != "npose") throw f.Invalid("pose must be tpose or npose");
                        break;
                    case "countdown_s": m.CountdownS = Ranged(f, true, 0.0, Protocol.MaxCountdownS); break;
                    case "hold_s": m.HoldS = Ranged(f, true, Protocol.MinHoldS, Protocol.MaxHoldS); break;
                    default: f.R.Skip(); break;
                }
            }
            if (!hasPerformer) throw Missing("calibrate", "performer");
            return m;
        }


        static FipMessage YawReset(Fields f, int n)
        {
            var m = new YawResetCommand();
            bool hasPerformer = false;
            for (int i = 0; i < n; i++)
            {
                string key = f.NextKey();
                if (CommandKey(f, key, m)) continue;
                if (key == "performer") { m.Performer = PerformerId(f); hasPerformer = true; }
                else f.R.Skip();
            }
            if (!hasPerformer) throw Missing("yaw_reset", "performer");
            return m;
        }

        static FipMessage SetMeasurements(Fields f, int n)
        {
            var m = new SetMeasurementsCommand();
            int seen = 0;
            for (int i = 0; i < n; i++)
            {
                string key = f.NextKey();
                if (CommandKey(f, key, m)) continue;
                if (key == "performer") { m.Performer = PerformerId(f); seen |= 1; }
                else if (key == "measurements") { m.Measurements = MeasurementsOf(f, true); seen |= 2; }
                else f.R.Skip();
            }
            if ((seen & 1) == 0) throw Missing("set_measurements", "performer");
            if ((seen & 2) == 0) throw Missing("set_measurements", "measurements");
            return m;
        }

        static FipMessage Ping(Fields f, int n)
        {
            var m = new PingCommand();
            bool hasTime = false;
            for (int i = 0; i < n; i++)
            {
                string key = f.NextKey();
                if (CommandKey(f, key, m)) continue;
                if (key == "t_us") { m.TimeUs = f.Long(); hasTime = true; }
                else f.R.Skip();
            }
            if (!hasTime) throw Missing("ping", "t_us");
            return m;
        }
    }
}
