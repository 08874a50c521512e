"""CAN log files: reading every format tirevs accepts, writing candump ``-L``."""
