"""feedd driver plugin for a Franka arm (Panda, FR3) with its hand, through franky (libfranka)."""
