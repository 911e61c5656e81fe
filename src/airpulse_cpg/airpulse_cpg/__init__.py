"""STAR phase-domain rhythm generator (CPG) and wing servo calibration."""
