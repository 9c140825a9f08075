"""Communication faults: impairments of the bench's transports, declared, scheduled, seeded."""
