//! trainer: expert behaviours, behaviour cloning and the choreographer.
