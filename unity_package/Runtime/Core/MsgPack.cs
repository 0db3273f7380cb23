// A small msgpack reader and writer (https://github.com/msgpack/msgpack/blob/master/spec.md).
// Hand-written rather than MessagePack-CSharp: no dependency, and no AOT code generation
// under IL2CPP. The reader is pull-style and reusable (Reset): numbers, Skip and keys read
// through a KeyCache allocate nothing, so decoding a 60 Hz frame makes no garbage;
// ReadValue() builds a generic tree for tests and unknown messages.
// Every read is bounds-checked: truncated or malformed input throws MsgPackException.
// The writer is in MsgPackWriter.cs.
using System;
using System.Collections.Generic;
using System.Runtime.InteropServices;
using System.Text;

namespace FipBridge
{
    public class MsgPackException : Exception
    {
        public MsgPackException(string message) : base(message) { }
    }

    public enum MsgPackType { Nil, Bool, Int, Float, Str, Bin, Array, Map, Ext }

    /// <summary>float32 bits without allocating (BitConverter.GetBytes would, per float;
    /// Int32BitsToSingle is missing from older Unity profiles).</summary>
    [StructLayout(LayoutKind.Explicit)]
    struct Float32Bits
    {
        [FieldOffset(0)] public uint Bits;
        [FieldOffset(0)] public float Value;
    }

    /// <summary>An ext value, kept only so unknown keys holding one can be skipped or shown.</summary>
    public struct MsgPackExt
    {
        public sbyte TypeCode;
        public byte[] Data;
    }

    public class MsgPackReader
    {
        public const int MaxDepth = 64;
        byte[] _buf;
        int _end;
        int _pos;

        /// <summary>An empty reader, for Reset.</summary>
        public MsgPackReader() { _buf = new byte[0]; }

        public MsgPackReader(byte[] buffer) : this(buffer, 0, buffer.Length) { }

        public MsgPackReader(byte[] buffer, int offset, int count) { Reset(buffer, offset, count); }

        /// <summary>Read another buffer with the same reader (no allocation).</summary>
        public void Reset(byte[] buffer, int offset, int count)
        {
            if (buffer == null) throw new ArgumentNullException("buffer");
            if (offset < 0 || count < 0 || offset + count > buffer.Length) throw new ArgumentOutOfRangeException("count");
            _buf = buffer; _pos = offset; _end = offset + count;
        }

        public int Position { get { return _pos; } }
        public bool AtEnd { get { return _pos >= _end; } }

        void Need(int n)
        {
            if (n < 0 || _end - _pos < n)
                throw new MsgPackException(string.Format(
                    "truncated msgpack: need {0} bytes at offset {1}, only {2} left", n, _pos, _end - _pos));
        }

        byte Byte() { Need(1); return _buf[_pos++]; }

        ulong BigEndian(int n)
        {
            Need(n);
            ulong v = 0;
            for (int i = 0; i < n; i++) v = (v << 8) | _buf[_pos++];
            return v;
        }

        MsgPackException Unexpected(string wanted, byte b)
        {
            return new MsgPackException(string.Format("expected {0} at offset {1}, found byte 0x{2:x2} ({3})",
                wanted, _pos - 1, b, Describe(b)));
        }

        static string Describe(byte b)
        {
            return b == 0xc1 ? "reserved" : TypeOf(b).ToString().ToLowerInvariant();
        }

        static MsgPackType TypeOf(byte b)
        {
            if (b <= 0x7f || b >= 0xe0) return MsgPackType.Int;
            if (b <= 0x8f) return MsgPackType.Map;
            if (b <= 0x9f) return MsgPackType.Array;
            if (b <= 0xbf) return MsgPackType.Str;
            switch (b)
            {
                case 0xc0: return MsgPackType.Nil;
                case 0xc2: case 0xc3: return MsgPackType.Bool;
                case 0xc4: case 0xc5: case 0xc6: return MsgPackType.Bin;
                case 0xc7: case 0xc8: case 0xc9: case 0xd4: case 0xd5: case 0xd6: case 0xd7: case 0xd8: return MsgPackType.Ext;
                case 0xca: case 0xcb: return MsgPackType.Float;
                case 0xd9: case 0xda: case 0xdb: return MsgPackType.Str;
                case 0xdc: case 0xdd: return MsgPackType.Array;
                case 0xde: case 0xdf: return MsgPackType.Map;
                case 0xc1: throw new MsgPackException("reserved byte 0xc1 in msgpack");
                default: return MsgPackType.Int;   // 0xcc..0xd3
            }
        }

        public MsgPackType PeekType()
        {
            Need(1);
            byte b = _buf[_pos];
            if (b == 0xc1) throw new MsgPackException(string.Format("reserved byte 0xc1 at offset {0}", _pos));
            return TypeOf(b);
        }

        public bool TryReadNil()
        {
            Need(1);
            if (_buf[_pos] != 0xc0) return false;
            _pos++;
            return true;
        }

        public bool ReadBool()
        {
            byte b = Byte();
            if (b == 0xc2) return false;
            if (b == 0xc3) return true;
            throw Unexpected("bool", b);
        }

        /// <summary>Any integer width; throws if the value does not fit a long.</summary>
        public long ReadInt64()
        {
            byte b = Byte();
            if (b <= 0x7f) return b;
            if (b >= 0xe0) return (sbyte)b;
            switch (b)
            {
                case 0xcc: return (long)BigEndian(1);
                case 0xcd: return (long)BigEndian(2);
                case 0xce: return (long)BigEndian(4);
                case 0xcf:
                    ulong u = BigEndian(8);
                    if (u > long.MaxValue) throw new MsgPackException("uint64 " + u + " does not fit a long");
                    return (long)u;
                case 0xd0: return (sbyte)BigEndian(1);
                case 0xd1: return (short)BigEndian(2);
                case 0xd2: return (int)BigEndian(4);
                case 0xd3: return (long)BigEndian(8);
            }
            throw Unexpected("integer", b);
        }

        public int ReadInt32()
        {
            long v = ReadInt64();
            if (v < int.MinValue || v > int.MaxValue) throw new MsgPackException("integer " + v + " does not fit an int");
            return (int)v;
        }

        /// <summary>float32, float64, or any integer, as a double.</summary>
        public double ReadDouble()
        {
            Need(1);
            byte b = _buf[_pos];
            if (b == 0xca) { _pos++; return new Float32Bits { Bits = (uint)BigEndian(4) }.Value; }
            if (b == 0xcb) { _pos++; return BitConverter.Int64BitsToDouble((long)BigEndian(8)); }
            if (b == 0xcf) { _pos++; return (double)BigEndian(8); }
            if (TypeOf(b) == MsgPackType.Int) return ReadInt64();
            _pos++;
            throw Unexpected("number", b);
        }

        public int ReadStringLength()
        {
            byte b = Byte();
            if (b >= 0xa0 && b <= 0xbf) return b & 0x1f;
            if (b == 0xd9) return (int)BigEndian(1);
            if (b == 0xda) return (int)BigEndian(2);
            if (b == 0xdb) return Length(BigEndian(4));
            throw Unexpected("string", b);
        }

        // A length the buffer cannot hold is truncation, reported before any allocation.
        int Length(ulong n)
        {
            if (n > (ulong)(_end - _pos))
                throw new MsgPackException(string.Format("truncated msgpack: {0} bytes announced at offset {1}, only {2} left", n, _pos, _end - _pos));
            return (int)n;
        }

        static readonly UTF8Encoding StrictUtf8 = new UTF8Encoding(false, true);

        public string ReadString()
        {
            int n = ReadStringLength();
            Need(n);
            string s;
            try { s = StrictUtf8.GetString(_buf, _pos, n); }
            catch (ArgumentException) { throw new MsgPackException(string.Format("invalid UTF-8 in string at offset {0}", _pos)); }
            _pos += n;
            return s;
        }

        /// <summary>A string through a cache of short strings seen before (map keys, type
        /// names): the same bytes give the same string instance, without allocating.</summary>
        public string ReadString(KeyCache cache)
        {
            if (cache == null) return ReadString();
            int start = _pos;
            int n = ReadStringLength();
            Need(n);
            string s = cache.Find(_buf, _pos, n);
            if (s == null)
            {
                _pos = start;
                s = ReadString();
                cache.Add(_buf, _pos - n, n, s);
                return s;
            }
            _pos += n;
            return s;
        }

        public byte[] ReadBinary()
        {
            byte b = Byte();
            int n;
            if (b == 0xc4) n = (int)BigEndian(1);
            else if (b == 0xc5) n = (int)BigEndian(2);
            else if (b == 0xc6) n = Length(BigEndian(4));
            else throw Unexpected("bin", b);
            Need(n);
            var data = new byte[n];
            Buffer.BlockCopy(_buf, _pos, data, 0, n);
            _pos += n;
            return data;
        }

        public int ReadArrayHeader()
        {
            byte b = Byte();
            if (b >= 0x90 && b <= 0x9f) return b & 0x0f;
            if (b == 0xdc) return (int)BigEndian(2);
            if (b == 0xdd) return CheckCount(Length(BigEndian(4)), 1);
            throw Unexpected("array", b);
        }

        public int ReadMapHeader()
        {
            byte b = Byte();
            if (b >= 0x80 && b <= 0x8f) return b & 0x0f;
            if (b == 0xde) return (int)BigEndian(2);
            if (b == 0xdf) return CheckCount(Length(BigEndian(4)), 2);
            throw Unexpected("map", b);
        }

        // Each element takes at least one byte: a count the buffer cannot hold is truncation,
        // caught before anyone allocates a list of that size.
        int CheckCount(int n, int bytesPerItem)
        {
            if ((long)n * bytesPerItem > _end - _pos)
                throw new MsgPackException(string.Format("truncated msgpack: {0} items announced at offset {1}, only {2} bytes left", n, _pos, _end - _pos));
            return n;
        }

        MsgPackExt ReadExt()
        {
            int n = ExtLength(Byte());
            var ext = new MsgPackExt { TypeCode = (sbyte)Byte() };
            Need(n);
            ext.Data = new byte[n];
            Buffer.BlockCopy(_buf, _pos, ext.Data, 0, n);
            _pos += n;
            return ext;
        }

        /// <summary>The data length of an ext whose lead byte <paramref name="b"/> was just
        /// read (the length bytes of ext 8/16/32 follow it).</summary>
        int ExtLength(byte b)
        {
            switch (b)
            {
                case 0xd4: return 1;
                case 0xd5: return 2;
                case 0xd6: return 4;
                case 0xd7: return 8;
                case 0xd8: return 16;
                case 0xc7: return (int)BigEndian(1);
                case 0xc8: return (int)BigEndian(2);
                case 0xc9: return Length(BigEndian(4));
                default: throw Unexpected("ext", b);
            }
        }

        /// <summary>Skip one value of any type (unknown keys are ignored, per the protocol);
        /// allocates nothing. Strings are still checked to be valid UTF-8.</summary>
        public void Skip() { SkipValue(0); }

        void SkipValue(int depth)
        {
            if (depth > MaxDepth) throw new MsgPackException("msgpack nested deeper than " + MaxDepth);
            MsgPackType t = PeekType();
            byte b = _buf[_pos];
            switch (t)
            {
                case MsgPackType.Nil: _pos++; return;
                case MsgPackType.Bool: _pos++; return;
                case MsgPackType.Int:
                    if (b == 0xcf) { _pos++; Need(8); _pos += 8; return; }
                    ReadInt64();
                    return;
                case MsgPackType.Float: _pos++; SkipBytes(b == 0xca ? 4 : 8); return;
                case MsgPackType.Str:
                {
                    int n = ReadStringLength();
                    Need(n);
                    if (!Utf8.IsValid(_buf, _pos, n)) throw new MsgPackException(string.Format("invalid UTF-8 in string at offset {0}", _pos));
                    _pos += n;
                    return;
                }
                case MsgPackType.Bin:
                {
                    _pos++;
                    int n = b == 0xc4 ? (int)BigEndian(1) : b == 0xc5 ? (int)BigEndian(2) : Length(BigEndian(4));
                    SkipBytes(n);
                    return;
                }
                case MsgPackType.Ext:
                {
                    _pos++;
                    SkipBytes(ExtLength(b) + 1);   // the type byte, then the data
                    return;
                }
                case MsgPackType.Array:
                {
                    int n = ReadArrayHeader();
                    for (int i = 0; i < n; i++) SkipValue(depth + 1);
                    return;
                }
                default:
                {
                    int n = ReadMapHeader();
                    for (int i = 0; i < 2 * n; i++) SkipValue(depth + 1);
                    return;
                }
            }
        }

        void SkipBytes(int n) { Need(n); _pos += n; }

        /// <summary>One value as a generic tree: null, bool, long (ulong above long.MaxValue),
        /// float, double, string, byte[], List&lt;object&gt;, Dictionary&lt;object, object&gt;, MsgPackExt.</summary>
        public object ReadValue() { return ReadValue(0, true); }

        object ReadValue(int depth, bool build)
        {
            if (depth > MaxDepth) throw new MsgPackException("msgpack nested deeper than " + MaxDepth);
            switch (PeekType())
            {
                case MsgPackType.Nil: _pos++; return null;
                case MsgPackType.Bool: return ReadBool();
                case MsgPackType.Int:
                    if (_buf[_pos] == 0xcf)
                    {
                        _pos++;
                        ulong u = BigEndian(8);
                        return u > long.MaxValue ? (object)u : (object)(long)u;
                    }
                    return ReadInt64();
                case MsgPackType.Float:
                    if (_buf[_pos] == 0xca) return (float)ReadDouble();
                    return ReadDouble();
                case MsgPackType.Str: return ReadString();
                case MsgPackType.Bin: return ReadBinary();
                case MsgPackType.Ext: return ReadExt();
                case MsgPackType.Array:
                {
                    int n = ReadArrayHeader();
                    var list = build ? new List<object>(n) : null;
                    for (int i = 0; i < n; i++)
                    {
                        object v = ReadValue(depth + 1, build);
                        if (build) list.Add(v);
                    }
                    return list;
                }
                default:
                {
                    int n = ReadMapHeader();
                    var map = build ? new Dictionary<object, object>(n) : null;
                    for (int i = 0; i < n; i++)
                    {
                        object k = ReadValue(depth + 1, build);
                        object v = ReadValue(depth + 1, build);
                        if (!build) continue;
                        if (k == null || k is List<object> || k is Dictionary<object, object>)
                            throw new MsgPackException("unsupported msgpack map key type");
                        if (k is byte[]) k = Convert.ToBase64String((byte[])k);
                        map[k] = v;   // the last duplicate wins, as in Python's msgpack
                    }
                    return map;
                }
            }
        }
    }
}
