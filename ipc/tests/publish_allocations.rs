//! How many heap allocations the publish and receive paths make per message. iceoryx2 0.10's
//! `loan_uninit` allocates once per call (an `Rc` in the sample's state); this pins the figure
//! so a change shows up, and documents it for the 1 kHz loops that publish every tick.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

use tactus_ipc::bus::SampleTopic;
use tactus_ipc::{Bus, JointSample};

struct Counting;
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

// SAFETY: forwards to the system allocator and only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn one_allocation_per_published_sample_none_per_receive() {
    let prefix = format!("tactus-alloc-{}", std::process::id());
    let bus = Bus::new(&prefix, "alloc").unwrap();
    let publisher = bus.publisher::<SampleTopic>().unwrap();
    let subscriber = bus.subscriber::<SampleTopic>().unwrap();
    let sample = JointSample::default();
    // Warm up: connections are made on the first sends.
    for _ in 0..10 {
        publisher.send(&sample).unwrap();
        while subscriber.next().unwrap().is_some() {}
    }
    let n = 1000;
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    for _ in 0..n {
        publisher.send(&sample).unwrap();
    }
    let sent = ALLOCATIONS.load(Ordering::Relaxed) - before;
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    let mut got = 0;
    while subscriber.next().unwrap().is_some() {
        got += 1;
    }
    let received = ALLOCATIONS.load(Ordering::Relaxed) - before;
    println!("{n} sends: {sent} allocations; {got} receives: {received} allocations");
    assert!(
        sent <= n,
        "more than one allocation per send: {sent} for {n}"
    );
    assert_eq!(received, 0, "receiving allocates");
}
