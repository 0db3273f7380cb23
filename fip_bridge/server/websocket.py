"""The server's WebSocket endpoint: the handshake policy and each client's messages.

Each WebSocket client has a bounded queue (``clients.Client``): frames beyond
``ServerConfig.queue`` drop the oldest, ``performers``/``status`` coalesce, replies are
capped; a client that takes nothing off it for ``STALL_S`` is disconnected, so a slow client
loses frames and never delays the others. Client messages are capped at 64 KiB (websockets
closes with 1009 beyond) and by a per-client message and byte rate (an error, then close
1008); the loop takes one message per turn, so a flood cannot hold it. At the handshake: the
``Origin`` policy (HTTP 403: no Origin, the server's own pages and ``allow_origins`` only, so
a web page cannot drive the server), the token when set (401), the number of clients (503).
The browser viewer is served on the same port.

A mixin, like ``wiring.InputsOutputs``, so ``Server`` keeps one set of state: it uses the
server's ``cfg``, ``port``, ``clock``, ``engine``, ``clients``, ``stats``, ``_ratelog``,
``_commands``, ``_frame_written``, ``_assign_request`` and ``_apply`` (``app.py``).
"""

from __future__ import annotations

import asyncio
import hmac
from urllib.parse import parse_qs, urlsplit

from websockets.exceptions import ConnectionClosed

from ..outputs import protocol as proto
from .clients import BYTE_RATE, COMMAND_RATE, MSG_RATE, Client, origin_allowed, viewer_response

MAX_CLIENTS = 64
MAX_MESSAGE = proto.MAX_CLIENT_MESSAGE
WS_PATH = "/ws"


class WebSocketEndpoint:
    def _process_request(self, connection, request):
        try:
            url = urlsplit(request.path)
        except ValueError:  # e.g. "//[x": not a URL we serve
            self.stats["refused"] += 1
            return connection.respond(400, "bad request target\n")
        if url.path != WS_PATH:
            return viewer_response(request.path)
        if not origin_allowed(request.headers, self.cfg.host, self.port, self.cfg.allow_origins):
            self.stats["refused"] += 1
            self.stats["refused_origin"] += 1
            self._ratelog("origin", "refused a WebSocket from origin %r (allow it with "
                          "--allow-origin)", request.headers.get("Origin"))
            return connection.respond(403, "this origin may not connect; see --allow-origin\n")
        if self.cfg.token is not None:
            got = parse_qs(url.query).get("token", [""])[0]
            if not hmac.compare_digest(got.encode(), self.cfg.token.encode()):
                self.stats["refused"] += 1
                return connection.respond(401, "a valid ?token= is required\n")
        if len(self.clients) >= MAX_CLIENTS:
            self.stats["refused"] += 1
            return connection.respond(503, "too many clients\n")
        return None

    async def _handler(self, ws) -> None:
        client = Client(ws, self.cfg.queue, self.clock)
        client.limit_send_buffer()
        self.clients.add(client)
        self.stats["clients_total"] += 1
        client.put(proto.encode_hello(self.engine.infos(), self.cfg.fps), key="hello")
        pump = asyncio.create_task(client.pump(self._frame_written))
        try:
            async for msg in ws:
                if not client.admit(len(msg), self.clock()):
                    await self._over_budget(client, pump)
                    break
                if not self._on_message(client, msg):
                    await self._over_budget(client, pump)
                    break
                if pump.done():
                    break
                await asyncio.sleep(0)  # one message per loop turn: a flood cannot hold the loop
        except ConnectionClosed:
            pass
        finally:
            self.clients.discard(client)
            pump.cancel()
            await asyncio.gather(pump, return_exceptions=True)

    async def _over_budget(self, client: Client, pump: asyncio.Task) -> None:
        self.stats["rate_limited"] += 1
        self._ratelog("rate", "closing a client over its budget (%g msg/s, %g KiB/s, %g "
                      "commands/s)", MSG_RATE, BYTE_RATE / 1024, COMMAND_RATE)
        await client.close_over_budget(pump)

    def _on_message(self, client: Client, data) -> bool:
        """Handle one client message; False: the client is past its command budget. State
        changes (calibrate, yaw reset, measurements, assign) cost milliseconds each, so they
        have their own budgets, per client and for the whole server."""
        try:
            cmd = proto.decode_client(data)
        except proto.ProtocolError as e:
            self.stats["bad_messages"] += 1
            client.put(proto.encode_error(e.code, e.message, e.id))
            return True
        if isinstance(cmd, proto.Subscribe):
            client.performers, client.convention = cmd.performers, cmd.convention
            client.status, client.positions = cmd.status, cmd.positions
            client.put(proto.encode_ack(cmd.id, "subscribe"))
        elif isinstance(cmd, proto.Ping):
            client.put(proto.encode_pong(cmd.t_us, int(self.clock() * 1e6)))
        elif not client.commands.take(1.0, self.clock()):
            return False                         # past its command budget: closed
        elif not self._commands.take(1.0, self.clock()):
            self.stats["busy_commands"] += 1     # many clients at once: refuse, stay open
            client.put(proto.encode_error("rate_limited", "the server is applying too many "
                                          "commands; try again in a moment", cmd.id))
        elif isinstance(cmd, proto.Assign):
            self._assign_request(client, cmd)   # wiring.py: interactive site assignment
        else:
            self._apply(cmd, client)
        return True
