"""The files a user keeps and edits: the rig file's schema and loader, the plant-parameter file, the emulator's section."""
