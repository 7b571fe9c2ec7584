"""Specifications of the drivers: exact bytes of the codecs, device classes on fake transports."""
