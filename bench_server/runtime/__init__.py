"""Soft-real-time runtime: fixed-cycle scheduling, timing log, lifecycle (asyncio lives here)."""
