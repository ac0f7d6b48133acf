//! kamen-rig (filled in by its issue).
