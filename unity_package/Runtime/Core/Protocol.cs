// The fip-bridge WebSocket protocol, version 1 (protocol/SPEC.md in the repository): one
// msgpack map per binary frame, keyed by "type". These are the messages as plain classes;
// ProtocolDecoder and ProtocolEncoder turn them into bytes and back, with no I/O of their own.
using System;
using System.Collections.Generic;

namespace FipBridge
{
    public static class Protocol
    {
        public const int Version = 1;
        public const int NumJoints = 24;
        /// <summary>Client -> server messages above this are refused (close code 1009).</summary>
        public const int MaxClientMessageBytes = 64 * 1024;
        /// <summary>What the client accepts from the server; the server's own are far smaller.</summary>
        public const int DefaultMaxServerMessageBytes = 1024 * 1024;

        // Limits the server enforces on commands (fip_bridge/outputs/protocol.py); the decoder
        // applies the same, so a command this package accepts is one the server accepts.
        public const long MaxPerformerId = int.MaxValue;
        public const int MaxSubscribed = 256;
        public const double MinHeight = 1.0, MaxHeight = 2.5, MinArm = 0.2, MaxArm = 1.2, MinLeg = 0.3, MaxLeg = 1.5;
        public const double MaxCountdownS = 30.0, MinHoldS = 0.5, MaxHoldS = 30.0;

        public const string Unity = "unity";
        public const string Model = "model";

        public const int FlagDegraded = 1, FlagCalibrating = 2, FlagNotCalibrated = 4, FlagTranslation = 8;

        // Error codes of the spec; ProtocolException.Code is one of these.
        public const string BadMessage = "bad_message", UnknownType = "unknown_type",
            UnknownPerformer = "unknown_performer", InvalidValue = "invalid_value", TooLarge = "too_large",
            RateLimited = "rate_limited";

        /// <summary>SMPL joint order, the order of every per-joint array on the wire.</summary>
        public static readonly string[] JointNames = {
            "pelvis", "L_hip", "R_hip", "spine1", "L_knee", "R_knee", "spine2", "L_ankle",
            "R_ankle", "spine3", "L_foot", "R_foot", "neck", "L_collar", "R_collar", "head",
            "L_shoulder", "R_shoulder", "L_elbow", "R_elbow", "L_wrist", "R_wrist", "L_hand", "R_hand",
        };
        public static readonly int[] Parents = {
            -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21,
        };
        /// <summary>Unity HumanBodyBones name per joint; the hand ends have none.</summary>
        public static readonly string[] HumanoidBones = {
            "Hips", "LeftUpperLeg", "RightUpperLeg", "Spine", "LeftLowerLeg", "RightLowerLeg",
            "Chest", "LeftFoot", "RightFoot", "UpperChest", "LeftToes", "RightToes", "Neck",
            "LeftShoulder", "RightShoulder", "Head", "LeftUpperArm", "RightUpperArm",
            "LeftLowerArm", "RightLowerArm", "LeftHand", "RightHand", null, null,
        };
        /// <summary>The joint on the other side of the body (itself on the spine), for mirroring.</summary>
        public static readonly int[] MirrorJoint = {
            0, 2, 1, 3, 5, 4, 6, 8, 7, 9, 11, 10, 12, 14, 13, 15, 17, 16, 19, 18, 21, 20, 23, 22,
        };
    }

    /// <summary>A message that breaks the protocol; Code is the spec's error code.</summary>
    public class ProtocolException : Exception
    {
        public readonly string Code;
        /// <summary>The message's id, once it could be read (the server echoes it in its error).</summary>
        public long? Id;
        public ProtocolException(string code, string message) : base(message) { Code = code; }
    }

    public abstract class FipMessage
    {
        public abstract string Type { get; }
    }

    /// <summary>Client commands may carry an id, echoed in the ack or error.</summary>
    public abstract class FipCommand : FipMessage
    {
        public long? Id;
    }

    public class Measurements
    {
        public int Sex;          // 0 or 1
        public double Height;    // metres
        public double Arm;
        public double Leg;
    }

    public class PerformerInfo
    {
        public int Id;
        public string Name = "";
        public Measurements Measurements;
        public bool Calibrated;
        public Vec3[] RestOffsets;   // 24, or null when the server sent none
    }

    // ---- server -> client ----

    public class HelloMessage : FipMessage
    {
        public override string Type { get { return "hello"; } }
        public int ProtocolVersion = Protocol.Version;
        public string Server = "";
        public double Fps;
        public string Convention = Protocol.Unity;
        public string[] Joints;
        public string[] HumanoidBones;   // entries may be null
        public int[] Parents;
        public string[] Sites;
        public Vec3[] RestOffsets;
        public List<PerformerInfo> Performers = new List<PerformerInfo>();
    }

    public class FrameMessage : FipMessage
    {
        public override string Type { get { return "frame"; } }
        public int Performer;
        public long Seq;
        public long TimeUs;
        public Quat[] Rotations = new Quat[Protocol.NumJoints];   // local, SMPL order, unit
        public bool HasRootPosition;
        public Vec3 RootPosition;
        public int Flags;
        public long LatencyUs;
        public Vec3[] Positions;   // 24 world joint positions, only if subscribed with positions

        Vec3[] _positionStorage;

        /// <summary>This frame's own 24-entry positions array, made once (decoders and
        /// buffers reuse it, so frames with positions allocate nothing in steady state).</summary>
        public Vec3[] PositionStorage()
        {
            if (_positionStorage == null) _positionStorage = new Vec3[Protocol.NumJoints];
            return _positionStorage;
        }

        /// <summary>Every field back to its default, keeping the arrays (for reuse).</summary>
        public void ResetKeepingStorage()
        {
            Performer = 0; Seq = 0; TimeUs = 0; HasRootPosition = false; RootPosition = Vec3.Zero;
            Flags = 0; LatencyUs = 0; Positions = null;
            if (Rotations == null || Rotations.Length != Protocol.NumJoints) Rotations = new Quat[Protocol.NumJoints];
        }

        /// <summary>Copy another frame into this one, reusing this one's arrays.</summary>
        public void CopyFrom(FrameMessage o)
        {
            Performer = o.Performer; Seq = o.Seq; TimeUs = o.TimeUs;
            HasRootPosition = o.HasRootPosition; RootPosition = o.RootPosition;
            Flags = o.Flags; LatencyUs = o.LatencyUs;
            if (Rotations == null || Rotations.Length != o.Rotations.Length) Rotations = new Quat[o.Rotations.Length];
            Array.Copy(o.Rotations, Rotations, o.Rotations.Length);
            if (o.Positions == null) { Positions = null; return; }
            Vec3[] p = o.Positions.Length == Protocol.NumJoints ? PositionStorage() : new Vec3[o.Positions.Length];
            Array.Copy(o.Positions, p, o.Positions.Length);
            Positions = p;
        }

        /// <summary>A copy that owns its arrays (keep this, not a reused frame).</summary>
        public FrameMessage Clone()
        {
            var f = new FrameMessage();
            f.CopyFrom(this);
            return f;
        }

        /// <summary>From the model's convention to Unity's, in place (no allocation).</summary>
        public void ModelToUnityInPlace()
        {
            for (int i = 0; i < Rotations.Length; i++) Rotations[i] = Rotations[i].MirrorX();
            RootPosition = RootPosition.ModelToUnity();
            if (Positions != null)
                for (int i = 0; i < Positions.Length; i++) Positions[i] = Positions[i].ModelToUnity();
        }

        /// <summary>This frame in Unity's convention, from the model's (a copy).</summary>
        public FrameMessage ModelToUnity()
        {
            FrameMessage f = Clone();
            f.ModelToUnityInPlace();
            return f;
        }
    }

    public class SiteStatus
    {
        public string Site = "";
        public string State = "";    // streaming | stale | missing
        public double RateHz;
        public double Acc;
    }

    public class StatusMessage : FipMessage
    {
        public override string Type { get { return "status"; } }
        public int Performer;
        public double Fps;
        public double LatencyMs;
        public bool Degraded;
        public List<SiteStatus> Sites = new List<SiteStatus>();
        public string CalibrationState = "none";
        public double CalibrationRemainingS;
    }

    public class CalibrationMessage : FipMessage
    {
        public override string Type { get { return "calibration"; } }
        public int Performer;
        public string State = "";   // none | countdown | holding | done | failed
        public double RemainingS;
        public string Message = "";
    }

    public class PerformersMessage : FipMessage
    {
        public override string Type { get { return "performers"; } }
        public string Convention = Protocol.Unity;   // that of the rest offsets
        public List<PerformerInfo> Performers = new List<PerformerInfo>();
    }

    public class AckMessage : FipMessage
    {
        public override string Type { get { return "ack"; } }
        public long? Id;
        public string Request = "";
    }

    public class ErrorMessage : FipMessage
    {
        public override string Type { get { return "error"; } }
        public string Code = "";
        public string Message = "";
        public long? Id;
    }

    public class PongMessage : FipMessage
    {
        public override string Type { get { return "pong"; } }
        public long TimeUs;
        public long ServerTimeUs;
    }

    /// <summary>Not on the wire: the client's own connection state changes (connected,
    /// reconnecting after a dead link, stopped, paused), queued with the server's events so
    /// the main thread sees them in order.</summary>
    public class ConnectionMessage : FipMessage
    {
        public override string Type { get { return "connection"; } }
        public ConnectionState State;
        /// <summary>Why ("" when connected): the last error, a liveness timeout, "paused".</summary>
        public string Reason = "";
        /// <summary>Connections opened so far (counts reconnects).</summary>
        public long Connects;
    }

    // ---- client -> server ----

    public class SubscribeCommand : FipCommand
    {
        public override string Type { get { return "subscribe"; } }
        public int[] Performers;   // null: all
        public string Convention = Protocol.Unity;
        public bool Status;
        public bool Positions;   // also send the server's 24 world joint positions per frame
    }

    public class CalibrateCommand : FipCommand
    {
        public override string Type { get { return "calibrate"; } }
        public int Performer;
        public string Pose = "tpose";   // tpose | npose
        public double CountdownS = 3.0;
        public double HoldS = 3.0;
    }

    public class YawResetCommand : FipCommand
    {
        public override string Type { get { return "yaw_reset"; } }
        public int Performer;
    }

    public class SetMeasurementsCommand : FipCommand
    {
        public override string Type { get { return "set_measurements"; } }
        public int Performer;
        public Measurements Measurements = new Measurements();
    }

    public class PingCommand : FipCommand
    {
        public override string Type { get { return "ping"; } }
        public long TimeUs;
    }
}
