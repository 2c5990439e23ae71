"""Headless demos of the flows other than feeding (``feedd demo --flow drink|give``).

Each module has ``async def run(config: Config, args: argparse.Namespace) -> dict`` (the JSON summary the
issue names as a contract) and ``def print_summary(summary: dict) -> None`` (the human form), and
``def succeeded(summary: dict) -> bool`` (the exit code). The CLI builds the config from the flags.
"""
