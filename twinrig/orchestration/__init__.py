"""The three-process HIL runtime: emulator and controller processes over the bus,
their clocks (lockstep and realtime timerfd), configuration and orchestration."""
