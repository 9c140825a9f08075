"""The emulated transmission control unit: EOL functions and UDS diagnostics (sans-I/O)."""
