"""md's file formats: trajectories (xyz, LAMMPS dump, GSD), LAMMPS decks and runs."""
