"""Hardware-in-the-loop over CAN: drive protocols, pacing, safety, drive emulator."""
