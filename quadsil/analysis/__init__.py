"""What the command line reports: the paper report, the physical lower bound, the truth
analysis of a SIL run, the report of a fly run, and plots."""
