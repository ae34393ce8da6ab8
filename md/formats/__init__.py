"""md's file formats, one module per format: extended XYZ (:mod:`md.formats.xyz`), LAMMPS text
dumps (:mod:`md.formats.dump`), HOOMD's GSD (:mod:`md.formats.gsdfile`), any format and the index
of complete frames (:mod:`md.formats.trajectory`), the writer (:mod:`md.formats.writer`), what
they share (:mod:`md.formats.common`); LAMMPS decks and data files (:mod:`md.formats.lammps_input`)
and runs (:mod:`md.formats.lammps`).

Everything exchanges :class:`md.core.frame.Frame` (paper Sec. II conventions: cubic box of side
L, positions in [-L/2, L/2)^3, flow along y, gradient along z, lab-frame velocities, Lees-Edwards
offset ``shear_offset`` = delta = LAMMPS's yz tilt; the sheared cell is a = (L, 0, 0),
b = (0, L, 0), c = (0, delta, L)). docs/formats.md describes every format and convention.
Readers stream (one frame in memory at a time). A malformed or truncated file raises
:class:`powdershear.ParameterError` naming the file and the line number.
"""
