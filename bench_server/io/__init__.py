"""Transport adapters (ZeroMQ now; CAN, Modbus, OPC UA later). They depend on core only."""
