// String helpers of the msgpack reader that keep decoding allocation-free: strict UTF-8
// validation without decoding (for Skip), and the KeyCache that interns map keys.
using System;

namespace FipBridge
{
    /// <summary>Strict UTF-8 validation without decoding (what UTF8Encoding(throwOnInvalid)
    /// refuses: bad continuation bytes, overlong forms, surrogates, above U+10FFFF).</summary>
    static class Utf8
    {
        public static bool IsValid(byte[] b, int start, int n)
        {
            int i = start, end = start + n;
            while (i < end)
            {
                int c = b[i];
                if (c < 0x80) { i++; continue; }
                int len, min;
                if ((c & 0xe0) == 0xc0) { len = 2; min = 0x80; c &= 0x1f; }
                else if ((c & 0xf0) == 0xe0) { len = 3; min = 0x800; c &= 0x0f; }
                else if ((c & 0xf8) == 0xf0) { len = 4; min = 0x10000; c &= 0x07; }
                else return false;
                if (end - i < len) return false;
                for (int k = 1; k < len; k++)
                {
                    int cc = b[i + k];
                    if ((cc & 0xc0) != 0x80) return false;
                    c = (c << 6) | (cc & 0x3f);
                }
                if (c < min || c > 0x10ffff || (c >= 0xd800 && c <= 0xdfff)) return false;
                i += len;
            }
            return true;
        }
    }

    /// <summary>Short strings by their UTF-8 bytes, so repeated map keys decode to one shared
    /// instance and allocate nothing. Bounded (a hostile peer cannot grow it); not
    /// thread-safe: one per decoder.</summary>
    public sealed class KeyCache
    {
        public const int MaxLength = 48, Capacity = 512;
        readonly byte[][] _bytes = new byte[Capacity][];
        readonly string[] _strings = new string[Capacity];
        int _count;

        public int Count { get { return _count; } }

        static int Hash(byte[] b, int start, int n)
        {
            uint h = 2166136261;
            for (int i = 0; i < n; i++) h = (h ^ b[start + i]) * 16777619;
            return (int)(h & 0x7fffffff);
        }

        public string Find(byte[] b, int start, int n)
        {
            if (n > MaxLength) return null;
            for (int k = 0, slot = Hash(b, start, n) % Capacity; k < Capacity; k++, slot = (slot + 1) % Capacity)
            {
                byte[] key = _bytes[slot];
                if (key == null) return null;
                if (key.Length != n) continue;
                int i = 0;
                while (i < n && key[i] == b[start + i]) i++;
                if (i == n) return _strings[slot];
            }
            return null;
        }

        public void Add(byte[] b, int start, int n, string s)
        {
            if (n > MaxLength || _count >= Capacity / 2) return;   // half full at most: short probes
            int slot = Hash(b, start, n) % Capacity;
            while (_bytes[slot] != null) slot = (slot + 1) % Capacity;
            var key = new byte[n];
            Buffer.BlockCopy(b, start, key, 0, n);
            _bytes[slot] = key;
            _strings[slot] = s;
            _count++;
        }
    }
}
