// Network Pose sample, the transport-neutral half: one per player avatar (with its FipAvatar).
// On the mocap player's machine (isLocalMocapPlayer) it polls a PoseSender each frame with the
// performer's buffer from the FipConnection and hands ~128-byte PoseCodec messages to the
// transport; on every other machine the messages go into a PoseReceiver, which drives the
// avatar (FipAvatar.SetSource) with interpolation, stale fallback and blending as for a local
// avatar. The transport is the game's: FipNetcodePose (Netcode for GameObjects) in this
// sample, or anything implementing IPoseTransport. Without one, loopbackTo delivers to another
// avatar in the same scene through a simulated network, to see the result without networking.
using System.Collections.Generic;
using UnityEngine;

namespace FipBridge.Unity.Samples
{
    [AddComponentMenu("FIP Bridge/Samples/FIP Network Pose")]
    [RequireComponent(typeof(FipAvatar))]
    public class FipNetworkPose : MonoBehaviour, IPoseTransport
    {
        [Tooltip("This machine has the mocap link: send the avatar's performer. Off: drive the avatar from received poses. Netcode sets it (IsOwner).")]
        public bool isLocalMocapPlayer = true;
        [Tooltip("Poses per second sent (30 is smooth after interpolation: about 3.7 KB/s).")]
        [Range(5f, 60f)] public float sendRateHz = 30f;
        [Tooltip("Remote avatars show the pose this far behind the newest received: about three send periods hides internet jitter.")]
        [Range(0f, 300f)] public float receiveDelayMs = 100f;
        [Tooltip("Without a network: deliver to this (remote) avatar in the same scene, after Loopback Latency Ms.")]
        public FipNetworkPose loopbackTo;
        [Range(0f, 500f)] public float loopbackLatencyMs = 80f;

        FipAvatar _avatar;
        IPoseTransport _transport;
        PoseSender _sender;
        PoseReceiver _receiver;
        readonly Queue<KeyValuePair<double, byte[]>> _inFlight = new Queue<KeyValuePair<double, byte[]>>();

        public PoseReceiver Receiver { get { return _receiver; } }
        public PoseSender Sender { get { return _sender; } }

        /// <summary>Where poses go (FipNetcodePose calls this on spawn); null: loopbackTo.</summary>
        public void SetTransport(IPoseTransport transport)
        {
            _transport = transport;
            _sender = new PoseSender(transport ?? this);
        }

        /// <summary>A message from the network (the transport calls this).</summary>
        public void OnPoseMessage(byte[] data, int offset, int count)
        {
            _receiver.Receive(data, offset, count, FipClient.Now);
        }

        void Awake()
        {
            _avatar = GetComponent<FipAvatar>();
            _receiver = new PoseReceiver(receiveDelayMs / 1000.0);
            if (_sender == null) SetTransport(_transport);
        }

        void Update()
        {
            if (isLocalMocapPlayer)
            {
                _avatar.SetSource(null, null);   // the local avatar follows the connection
                FipConnection c = _avatar.Connection;
                FipSession s = c == null ? null : c.Session;
                if (s == null) return;
                _sender.RateHz = sendRateHz;
                _sender.Poll(s.Buffer(_avatar.performerId), s.RestOffsets(_avatar.performerId), FipClient.Now);
            }
            else
            {
                _receiver.Buffer.DelaySeconds = receiveDelayMs / 1000.0;
                _avatar.SetSource(_receiver.Buffer, _receiver.RestOffsets);
            }
            DeliverLoopback();
        }

        // IPoseTransport for the loopback: a copy per message is fine for a demo, not a game.
        void IPoseTransport.Send(byte[] data, int offset, int count)
        {
            if (loopbackTo == null) return;
            var copy = new byte[count];
            System.Array.Copy(data, offset, copy, 0, count);
            _inFlight.Enqueue(new KeyValuePair<double, byte[]>(FipClient.Now + loopbackLatencyMs / 1000.0, copy));
        }

        void DeliverLoopback()
        {
            while (_inFlight.Count > 0 && _inFlight.Peek().Key <= FipClient.Now)
            {
                byte[] m = _inFlight.Dequeue().Value;
                if (loopbackTo != null && loopbackTo._receiver != null) loopbackTo.OnPoseMessage(m, 0, m.Length);
            }
        }
    }
}
