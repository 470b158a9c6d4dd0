"""Pictures of postures (matplotlib, the ``[viz]`` extra); it imports the core only."""
