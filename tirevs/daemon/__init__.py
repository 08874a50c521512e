"""The long-running service: its threads, the bus it opens, its health file."""
