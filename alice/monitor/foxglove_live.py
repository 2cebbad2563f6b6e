"""``alice monitor --foxglove``: a Foxglove WebSocket server on the operator's machine.

The robot carries no Foxglove code: the monitor receives the telemetry over Zenoh (or reads
a recording) and re-serves it with foxglove-sdk's server (protocol
``foxglove.websocket.v1``) on the same channels as an MCAP recording
(:mod:`alice.monitor.channels`). A channel is advertised when its first message arrives.
The server is the SDK's (Rust, its own threads): logging a message copies it to the
subscribed clients' queues and returns; a slow client loses messages, not the monitor.
"""

from __future__ import annotations

from types import TracebackType
from typing import Any, Self

from alice.errors import ConfigError
from alice.monitor.channels import ChannelMessage, channel_messages, schema_for

DEFAULT_PORT = 8765


class FoxgloveLive:
    """The SDK's WebSocket server and one channel per topic, fed with monitor messages."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1") -> None:
        self.host, self.requested_port = host, port
        self.port: int | None = None
        self.messages = 0
        self._context: Any = None
        self._server: Any = None
        self._channels: dict[str, Any] = {}
        self._sequence = 0

    def __enter__(self) -> Self:
        import foxglove

        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name="alice monitor",
                host=self.host,
                port=self.requested_port,
                context=self._context,
            )
        except RuntimeError as exc:
            raise ConfigError(
                f"cannot start the Foxglove server on {self.host}:{self.requested_port}: {exc}; "
                "is another monitor using that port? choose another with --foxglove PORT"
            ) from None
        self.port = int(self._server.port)
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def close(self) -> None:
        if self._server is not None:
            self._server.stop()
            self._server = None
        for channel in self._channels.values():
            channel.close()
        self._channels.clear()

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _channel(self, cm: ChannelMessage) -> Any:
        channel = self._channels.get(cm.topic)
        if channel is None:
            import foxglove

            spec = schema_for(cm.suffix)
            schema = foxglove.Schema(name=spec.name, encoding=spec.encoding, data=spec.data)
            channel = foxglove.Channel(
                cm.topic,
                schema=schema,
                message_encoding=spec.message_encoding,
                context=self._context,
                metadata={"robot_id": cm.robot_id},
            )
            self._channels[cm.topic] = channel
        return channel

    def take(self, msg: Any) -> None:
        """Log one monitor message on its channels (stamped with its receive time)."""
        if self._server is None:
            return
        self._sequence += 1
        for cm in channel_messages(msg, self._sequence):
            self._channel(cm).log(cm.data, log_time=cm.log_time_ns)
        self.messages += 1
