"""Population RL: K compatible policies (same task, algorithm and settings; own seeds, envs, replay
buffers and rewards) trained in one process as one batched network; see ``docs/population.md``."""
