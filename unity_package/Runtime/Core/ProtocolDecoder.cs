// Bytes -> protocol messages, sans I/O. Every problem becomes a ProtocolException whose Code
// is the spec's error code: bad_message (not msgpack, not a map, no type, a field of the
// wrong type or missing), unknown_type, invalid_value (a well-typed value out of range:
// non-finite numbers, zero quaternions, an unknown convention), too_large (over the limit).
// Unknown keys are skipped, so newer servers stay readable. Quaternions come out unit length.
using System;
using System.Collections.Generic;

namespace FipBridge
{
    /// <summary>A decoder that reuses its state: the reader, the key strings and one
    /// FrameMessage, so decoding frames in steady state allocates nothing. The frame it
    /// returns is overwritten by the next Decode (Clone() what you keep). Not thread-safe:
    /// one per receive thread (FipSession keeps one).</summary>
    public sealed class MessageDecoder
    {
        internal readonly ProtocolDecoder.Fields Fields;
        /// <summary>The FrameMessage every decoded frame is written into.</summary>
        public readonly FrameMessage Frame = new FrameMessage();

        public MessageDecoder()
        {
            Fields = new ProtocolDecoder.Fields(new MsgPackReader()) { Keys = new KeyCache(), Reuse = Frame };
        }

        public FipMessage Decode(byte[] data, int offset, int count, int maxBytes)
        {
            return ProtocolDecoder.Decode(Fields, data, offset, count, maxBytes);
        }
    }

    public static partial class ProtocolDecoder
    {
        /// <summary>A fresh message (nothing reused); see MessageDecoder for the receive path.</summary>
        public static FipMessage Decode(byte[] data)
        {
            return Decode(data, 0, data.Length, Protocol.DefaultMaxServerMessageBytes);
        }

        public static FipMessage Decode(byte[] data, int offset, int count, int maxBytes)
        {
            return Decode(new Fields(new MsgPackReader()), data, offset, count, maxBytes);
        }

        internal static FipMessage Decode(Fields f, byte[] data, int offset, int count, int maxBytes)
        {
            if (count > maxBytes)
                throw new ProtocolException(Protocol.TooLarge, string.Format("message of {0} bytes exceeds the {1}-byte limit", count, maxBytes));
            long? id;
            f.R.Reset(data, offset, count);
            string type = Scan(f, out id);
            f.R.Reset(data, offset, count);
            f.Key = null;
            try
            {
                int n = f.R.ReadMapHeader();
                switch (type)
                {
                    case "hello": return Hello(f, n);
                    case "frame": return Frame(f, n);
                    case "status": return Status(f, n);
                    case "calibration": return Calibration(f, n);
                    case "performers": return PerformersMsg(f, n);
                    case "ack": return Ack(f, n);
                    case "error": return Error(f, n);
                    case "pong": return Pong(f, n);
                    case "subscribe": return Subscribe(f, n);
                    case "calibrate": return Calibrate(f, n);
                    case "yaw_reset": return YawReset(f, n);
                    case "set_measurements": return SetMeasurements(f, n);
                    case "ping": return Ping(f, n);
                    default:
                        string shown = type.Length > 64 ? type.Substring(0, 64) : type;
                        throw new ProtocolException(Protocol.UnknownType, "unknown message type '" + shown + "'");
                }
            }
            catch (MsgPackException e)   // Scan read the whole message, so this is rare
            {
                string where = f.Key == null ? "" : " (field '" + f.Key + "')";
                throw new ProtocolException(Protocol.BadMessage, e.Message + where) { Id = id };
            }
            catch (ProtocolException e)
            {
                e.Id = id;
                throw;
            }
        }

        /// <summary>First pass over the whole message: one msgpack map, nothing after it, an
        /// integer (or nil) id and a string type. Errors here carry no id, as the server's.</summary>
        static string Scan(Fields keys, out long? id)
        {
            MsgPackReader r = keys.R;
            id = null;
            string type = null;
            bool hasType = false, idBad = false;
            try
            {
                if (r.AtEnd) throw new ProtocolException(Protocol.BadMessage, "empty message");
                if (r.PeekType() != MsgPackType.Map) { r.Skip(); CheckEnd(r); throw new ProtocolException(Protocol.BadMessage, "a message is a msgpack map"); }
                int n = r.ReadMapHeader();
                for (int i = 0; i < n; i++)
                {
                    string key = keys.NextKey();
                    if (key == "type")
                    {
                        if (r.PeekType() == MsgPackType.Str) { type = r.ReadString(keys.Keys); hasType = true; }
                        else r.Skip();
                    }
                    else if (key == "id")
                    {
                        if (r.TryReadNil()) id = null;
                        else if (r.PeekType() != MsgPackType.Int) { r.Skip(); idBad = true; }
                        else id = r.ReadInt64();
                    }
                    else r.Skip();
                }
                CheckEnd(r);
            }
            catch (MsgPackException e)
            {
                throw new ProtocolException(Protocol.BadMessage, "not one msgpack value: " + e.Message);
            }
            if (idBad) { id = null; throw new ProtocolException(Protocol.BadMessage, "'id' must be an integer"); }
            if (!hasType) throw new ProtocolException(Protocol.BadMessage, "no string 'type'") { Id = id };
            return type;
        }

        static void CheckEnd(MsgPackReader r)
        {
            if (!r.AtEnd) throw new MsgPackException("trailing bytes after the message at offset " + r.Position);
        }

        // ---- typed field readers: the key being read is remembered for error messages ----

        internal sealed class Fields
        {
            public readonly MsgPackReader R;
            public string Key;
            /// <summary>Where keys are interned (null: allocate each).</summary>
            public KeyCache Keys;
            /// <summary>The frame to decode into (null: a new one per frame).</summary>
            public FrameMessage Reuse;
            public Fields(MsgPackReader r) { R = r; }

            /// <summary>The next key; null for non-string keys (whose value the caller skips).</summary>
            public string NextKey()
            {
                Key = null;
                if (R.PeekType() != MsgPackType.Str) { R.Skip(); return null; }
                Key = R.ReadString(Keys);
                return Key;
            }

            ProtocolException Bad(string what)
            {
                return new ProtocolException(Protocol.BadMessage, string.Format("field '{0}': expected {1}", Key, what));
            }

            public ProtocolException Invalid(string what)
            {
                return new ProtocolException(Protocol.InvalidValue, string.Format("field '{0}': {1}", Key, what));
            }

            public MsgPackType Peek() { return R.PeekType(); }

            public string Str()
            {
                if (Peek() != MsgPackType.Str) throw Bad("a string");
                return R.ReadString();
            }

            public string StrOrNil() { return R.TryReadNil() ? null : Str(); }

            public bool Bool()
            {
                if (Peek() != MsgPackType.Bool) throw Bad("a bool");
                return R.ReadBool();
            }

            public long Long()
            {
                if (Peek() != MsgPackType.Int) throw Bad("an integer");
                return R.ReadInt64();
            }

            public int Int()
            {
                long v = Long();
                if (v < int.MinValue || v > int.MaxValue) throw Invalid("integer out of range");
                return (int)v;
            }

            public long? LongOrNil() { return R.TryReadNil() ? (long?)null : Long(); }

            /// <summary>Any integer width or float32/64; never NaN or infinite.</summary>
            public double Num()
            {
                MsgPackType t = Peek();
                if (t != MsgPackType.Int && t != MsgPackType.Float) throw Bad("a number");
                double v = R.ReadDouble();
                if (!FipMath.Finite(v)) throw Invalid("not a finite number");
                return v;
            }

            public int Array()
            {
                if (Peek() != MsgPackType.Array) throw Bad("an array");
                return R.ReadArrayHeader();
            }

            public int Map()
            {
                if (Peek() != MsgPackType.Map) throw Bad("a map");
                return R.ReadMapHeader();
            }

            public Vec3 Vec()
            {
                if (Array() != 3) throw Bad("an array of 3 numbers");
                return new Vec3(Num(), Num(), Num());
            }

            public Vec3[] Vecs()
            {
                int n = Array();
                if (n != Protocol.NumJoints) throw Bad("24 [x, y, z] offsets");
                var v = new Vec3[n];
                for (int i = 0; i < n; i++) v[i] = Vec();
                return v;
            }

            public string[] Strs(bool nilAllowed)
            {
                int n = Array();
                var s = new string[n];
                for (int i = 0; i < n; i++) s[i] = nilAllowed ? StrOrNil() : Str();
                return s;
            }

            /// <summary>96 numbers into q[24], unit length.</summary>
            public void Rotations(Quat[] q)
            {
                if (Array() != 4 * Protocol.NumJoints) throw Bad("96 numbers (w, x, y, z per joint)");
                for (int j = 0; j < q.Length; j++)
                {
                    var raw = new Quat(Num(), Num(), Num(), Num());
                    double norm = raw.Norm;
                    if (!(norm > 1e-6) || !FipMath.Finite(norm)) throw Invalid("joint " + j + " has a zero quaternion");
                    // The server sends unit float32 quaternions; leave those bit-exact.
                    q[j] = Math.Abs(norm - 1.0) > 1e-6 ? raw.Normalized() : raw;
                }
            }
        }

        static ProtocolException Missing(string type, string key)
        {
            return new ProtocolException(Protocol.BadMessage, string.Format("'{0}' message lacks '{1}'", type, key));
        }

        static string Convention(Fields f)
        {
            string c = f.Str();
            if (c != Protocol.Unity && c != Protocol.Model) throw f.Invalid("unknown convention '" + c + "'");
            return c;
        }

        /// <summary>sex, height, arm, leg. Commands (strict) are held to the server's ranges;
        /// what the server reports is taken as it is.</summary>
        static Measurements MeasurementsOf(Fields f, bool strict)
        {
            var m = new Measurements();
            int n = f.Map(), seen = 0;
            string outer = f.Key;
            for (int i = 0; i < n; i++)
            {
                switch (f.NextKey())
                {
                    case "sex":
                        double sex = f.Num(); seen |= 1;
                        if (sex != 0 && sex != 1) throw f.Invalid("sex must be 0 (male) or 1 (female)");
                        m.Sex = (int)sex;
                        break;
                    case "height": m.Height = Ranged(f, strict, Protocol.MinHeight, Protocol.MaxHeight); seen |= 2; break;
                    case "arm": m.Arm = Ranged(f, strict, Protocol.MinArm, Protocol.MaxArm); seen |= 4; break;
                    case "leg": m.Leg = Ranged(f, strict, Protocol.MinLeg, Protocol.MaxLeg); seen |= 8; break;
                    default: f.R.Skip(); break;
                }
            }
            f.Key = outer;
            if (seen != 15) throw new ProtocolException(Protocol.BadMessage, "measurements need sex, height, arm and leg");
            return m;
        }

        static double Ranged(Fields f, bool strict, double lo, double hi)
        {
            double v = f.Num();
            if (strict && !(v >= lo && v <= hi)) throw f.Invalid(string.Format("must be in [{0}, {1}]", lo, hi));
            return v;
        }

        /// <summary>A performer id in a command: 0 .. 2^31-1.</summary>
        static int PerformerId(Fields f)
        {
            long v = f.Long();
            if (v < 0 || v > Protocol.MaxPerformerId) throw f.Invalid("performer id " + v + " out of range");
            return (int)v;
        }

    }
}
