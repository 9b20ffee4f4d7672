"""checkerpose.render: scene spec → image + ground truth (Mitsuba 3). Not yet implemented (issue 3)."""
