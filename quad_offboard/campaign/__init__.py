"""Campaigns: thousands of flights over parameter uncertainty (scenarios x controller presets x
parameter draws) through the batch runner, on a Dask cluster, into one tidy Parquet table, and the
robustness maps of ``campaign-report``. See docs/campaigns.md."""
