"""Board link: wire protocol codec, board_bridge node, simulated board with its physics plant,
legacy-log import."""
