"""training: learners, experiments and plots on top of torchnav."""
