"""Campaigns on the service: the jobs (HTTP process) and the worker (a process per campaign)."""
