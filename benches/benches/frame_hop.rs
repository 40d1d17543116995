//! The iceoryx2 frame hop for a 1280x720 frame: publish (loan, write the header,
//! send, notify) in one thread → wake-up of a listener in a WaitSet in another →
//! receive and validate, measured from the loan to the validated sample, and a
//! memcpy of the same frame for comparison (what zero-copy saves per hop).
//!
//! `cargo bench -p skywatch-benches --bench frame_hop`

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use skywatch_contract::{
    open_event, open_frames, validate_frame, Delivery, FrameHeader, Ipc, Names,
};

fn mono_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes the timespec we own.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn percentile(v: &mut [u64], q: f64) -> f64 {
    v.sort_unstable();
    v[((v.len() - 1) as f64 * q) as usize] as f64 / 1000.0
}

fn main() {
    set_log_level(LogLevel::Error);
    let (w, h) = (1280usize, 720usize);
    let names = Names::new(&format!("hop{}", std::process::id())).unwrap();
    let node = NodeBuilder::new().create::<Ipc>().unwrap();
    let frames = open_frames(&node, &names, 0, Delivery::Live).unwrap();
    let publisher = frames
        .publisher_builder()
        .initial_max_slice_len(w * h)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .unwrap();
    let event = open_event(&node, &names.frames(0)).unwrap();
    let notifier = event.notifier_builder().create().unwrap();
    let done = Arc::new(AtomicBool::new(false));
    let (tx, rx) = std::sync::mpsc::channel::<u64>();
    let names2 = names.clone();
    let done2 = done.clone();
    let consumer = std::thread::spawn(move || {
        let node = NodeBuilder::new().create::<Ipc>().unwrap();
        let frames = open_frames(&node, &names2, 0, Delivery::Live).unwrap();
        let sub = frames.subscriber_builder().create().unwrap();
        let event = open_event(&node, &names2.frames(0)).unwrap();
        let listener = event.listener_builder().create().unwrap();
        let ws = WaitSetBuilder::new().create::<Ipc>().unwrap();
        let guard = ws.attach_notification(&listener).unwrap();
        let _tick = ws.attach_interval(Duration::from_millis(100)).unwrap();
        while !done2.load(Ordering::Relaxed) {
            let _ = ws.wait_and_process_once(|id| {
                if id.has_event_from(&guard) {
                    let _ = listener.try_wait(|_| {});
                    while let Ok(Some(s)) = sub.receive() {
                        if validate_frame(s.user_header(), s.payload()).is_ok() {
                            let _ = tx.send(mono_ns() - s.user_header().capture_mono_ns);
                        }
                    }
                }
                CallbackProgression::Continue
            });
        }
    });
    std::thread::sleep(Duration::from_millis(200));
    let mut hops = Vec::new();
    for (label, period) in [
        ("30 Hz (idle wake-up)", Duration::from_millis(33)),
        ("back to back", Duration::ZERO),
    ] {
        hops.clear();
        for k in 0..300u64 {
            let t0 = mono_ns();
            let s = publisher.loan_slice_uninit(w * h).unwrap();
            // SAFETY: shared memory bytes are initialised; the frame is written below.
            let mut s = unsafe { s.assume_init() };
            s.payload_mut()[0] = k as u8;
            *s.user_header_mut() = FrameHeader::gray8(0, w as u32, h as u32, k, t0, 0);
            s.send().unwrap();
            notifier.notify().unwrap();
            if let Ok(ns) = rx.recv_timeout(Duration::from_secs(1)) {
                hops.push(ns);
            }
            if !period.is_zero() {
                std::thread::sleep(period);
            }
        }
        println!(
            "frame hop 1280x720, {label}: p50 {:.1} us, p90 {:.1} us, p99 {:.1} us ({} hops)",
            percentile(&mut hops, 0.5),
            percentile(&mut hops, 0.9),
            percentile(&mut hops, 0.99),
            hops.len()
        );
    }
    // A copy of one cold frame, for comparison.
    let bufs: Vec<Vec<u8>> = (0..32).map(|i| vec![i as u8; w * h]).collect();
    let mut dst = vec![0u8; w * h];
    let t0 = Instant::now();
    for b in bufs.iter().cycle().take(320) {
        dst.copy_from_slice(b);
        std::hint::black_box(&dst);
    }
    println!(
        "memcpy of one 1280x720 frame (cold source): {:.1} us",
        t0.elapsed().as_secs_f64() * 1e6 / 320.0
    );
    done.store(true, Ordering::Relaxed);
    let _ = consumer.join();
}
