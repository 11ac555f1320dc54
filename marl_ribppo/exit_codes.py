"""The exit codes of every command (README, "Exit codes"), in one place for both CLIs."""

EXIT_OK = 0
"""Success."""
EXIT_NEGATIVE = 1
"""A negative verdict: a replay that differs, an invalid file under ``scenarios validate``,
a failed study or robust-training run."""
EXIT_USAGE = 2
"""Bad input or usage: one ``marl-ribppo: error:`` line."""
EXIT_INTERRUPTED = 130
"""Interrupted (Ctrl-C, SIGINT), as a shell reports a process killed by SIGINT."""

__all__ = ["EXIT_INTERRUPTED", "EXIT_NEGATIVE", "EXIT_OK", "EXIT_USAGE"]
