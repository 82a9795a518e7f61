"""The paper's table and studies, the recorded PID search, the SB3 baseline and their statistics."""
