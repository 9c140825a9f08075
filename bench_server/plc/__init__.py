"""The emulated bench PLC: scan cycle, modes, interlocks, watchdog, tag map (sans-I/O)."""
