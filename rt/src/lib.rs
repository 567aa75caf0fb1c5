//! Real-time side of tactus: the real-time and lockstep drivers of the 1 kHz loops, the sampler,
//! the trajectory interpolator and the streaming beat tracker. Built up by the RT-core issue;
//! nothing here yet.
