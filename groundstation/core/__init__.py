"""The pure core: values in, values out; no asyncio, sockets, files or clocks."""
