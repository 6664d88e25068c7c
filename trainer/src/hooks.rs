//! What a training stage is given to call back into the run: a periodic deterministic
//! evaluation and a periodic resume checkpoint (behaviour cloning and the choreographer
//! each fix the two callback types).

/// Periodic callbacks of a stage: `eval` every `eval_every` training episodes,
/// `checkpoint` every `checkpoint_every` (0, or `None`: off).
pub struct Hooks<E, C> {
    pub eval_every: usize,
    pub eval: Option<E>,
    pub checkpoint_every: usize,
    pub checkpoint: Option<C>,
}

impl<E: Copy, C: Copy> Hooks<E, C> {
    /// No evaluations, no checkpoints.
    pub fn none() -> Self {
        Hooks {
            eval_every: 0,
            eval: None,
            checkpoint_every: 0,
            checkpoint: None,
        }
    }

    /// Periodic evaluations only.
    pub fn eval(eval_every: usize, eval: E) -> Self {
        Hooks {
            eval_every,
            eval: Some(eval),
            ..Hooks::none()
        }
    }

    /// The evaluation due after `episodes` training episodes, if any.
    pub fn eval_due(&self, episodes: usize) -> Option<E> {
        self.eval.filter(|_| due(self.eval_every, episodes))
    }

    /// The checkpoint due after `episodes` training episodes, if any.
    pub fn checkpoint_due(&self, episodes: usize) -> Option<C> {
        self.checkpoint
            .filter(|_| due(self.checkpoint_every, episodes))
    }
}

/// Whether an action every `every` episodes (0: never) is due after `episodes`.
fn due(every: usize, episodes: usize) -> bool {
    every > 0 && episodes.is_multiple_of(every)
}
