//! kamen-animator (filled in by its issue).
