"""What a set of runs scored: closed-loop metrics and R2 scores of commands."""
