"""Reference EOL test automation: a client of the virtual bench, through its protocols only.

It talks to ``bench-server run`` the way a plant's automation talks to a real bench: CAN
frames from the DBC (python-can + cantools), UDS over ISO-TP (udsoncan + can-isotp) and the
bench PLC over Modbus/TCP (pymodbus).  It never imports ``bench_server``.
"""

__version__ = "0.1.0"
