//! Learners of tactus: Q-learning of dance moves and learning from demonstration. Built up by
//! the learner issues; nothing here yet.
