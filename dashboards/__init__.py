"""Rerun views: live dashboard, MCAP replay into Rerun, incident reports."""
