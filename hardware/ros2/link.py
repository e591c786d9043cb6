"""Opening the transport a link names (zenoh or DDS): its own module, so that the
abstract :mod:`transport` imports neither implementation (they import it)."""

from __future__ import annotations

from .transport import LinkOptions, Ros2Error, Transport


def open_transport(options: LinkOptions) -> Transport:
    """The transport the options name, opened. Raises Ros2Error."""
    try:
        if options.transport == "zenoh":
            from .zenoh_transport import ZenohTransport

            transport: Transport = ZenohTransport(options)
        else:
            from .dds_transport import DdsTransport

            transport = DdsTransport(options)
    except ImportError as exc:
        raise Ros2Error(
            f"the {options.transport} transport needs the ros2 extra "
            f"(pip install 'escort-robot[ros2]'): {exc}"
        ) from None
    transport.open()
    return transport
