"""UDS (ISO 14229-1) diagnostic server of the TCU, sans-I/O: bytes in, bytes out."""
