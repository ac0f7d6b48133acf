//! kamen-avatar (filled in by its issue).
