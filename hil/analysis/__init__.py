"""After (or beside) the loop: traces, metrics, reports and trace regression."""
