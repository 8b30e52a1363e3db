"""pabal-monitor: a live view of a running cluster and summaries of finished runs."""
