"""Launch files, the airpulse command, MCAP recording, ground station, reports and identification."""
