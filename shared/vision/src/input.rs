//! What a camera's frames say about the camera itself: a black frame (lens
//! covered, night, a dead sensor) or a frozen one (the same picture again: a
//! stalled encoder or a network camera repeating its last frame), and the
//! stretches of frames they make.

use serde::Serialize;

use crate::GrayRef;

/// What kind of frame a frame is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameKind {
    /// A picture.
    Picture,
    /// Every pixel at most [`BLACK_LEVEL`].
    Black,
    /// Byte for byte the frame before (no sensor noise: a repeated frame).
    Frozen,
}

/// Brightest pixel of a black frame.
pub const BLACK_LEVEL: u8 = 24;

/// The kind of `curr`, given the frame before it.
pub fn frame_kind(prev: Option<GrayRef<'_>>, curr: GrayRef<'_>) -> FrameKind {
    let black = (0..curr.height).all(|y| curr.row(y).iter().all(|&v| v <= BLACK_LEVEL));
    if black {
        return FrameKind::Black;
    }
    match prev {
        Some(p)
            if p.width == curr.width
                && p.height == curr.height
                && (0..curr.height).all(|y| p.row(y) == curr.row(y)) =>
        {
            FrameKind::Frozen
        }
        _ => FrameKind::Picture,
    }
}

/// The stretches of black and frozen frames of a sequence, as inclusive frame
/// ranges `[first, last]`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Stretches {
    /// Stretches of black frames.
    pub black: Vec<[u64; 2]>,
    /// Stretches of frozen frames.
    pub frozen: Vec<[u64; 2]>,
}

impl Stretches {
    /// Takes in frame `frame` of kind `kind` (frames in order).
    pub fn push(&mut self, frame: u64, kind: FrameKind) {
        let list = match kind {
            FrameKind::Picture => return,
            FrameKind::Black => &mut self.black,
            FrameKind::Frozen => &mut self.frozen,
        };
        match list.last_mut() {
            Some(r) if r[1] + 1 == frame => r[1] = frame,
            _ => list.push([frame, frame]),
        }
    }

    /// No black or frozen frame?
    pub fn is_empty(&self) -> bool {
        self.black.is_empty() && self.frozen.is_empty()
    }

    /// "black frames 10-20, 31; frozen frames 40-45" (empty when there are none).
    pub fn describe(&self) -> String {
        let list = |v: &[[u64; 2]]| {
            v.iter()
                .map(|[a, b]| {
                    if a == b {
                        a.to_string()
                    } else {
                        format!("{a}-{b}")
                    }
                })
                .collect::<Vec<_>>()
                .join(", ")
        };
        let mut parts = Vec::new();
        if !self.black.is_empty() {
            parts.push(format!("black frames {}", list(&self.black)));
        }
        if !self.frozen.is_empty() {
            parts.push(format!("frozen frames {}", list(&self.frozen)));
        }
        parts.join("; ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn black_and_repeated_frames_are_told_from_pictures_and_gathered_into_stretches() {
        let (w, h) = (16, 8);
        let sky: Vec<u8> = (0..w * h).map(|i| 120 + (i % 7) as u8).collect();
        let mut noisy = sky.clone();
        noisy[5] ^= 1;
        let dark = vec![10u8; w * h];
        fn g(d: &[u8]) -> GrayRef<'_> {
            GrayRef::new(d, 16, 8, 16)
        }
        assert_eq!(frame_kind(None, g(&sky)), FrameKind::Picture);
        assert_eq!(frame_kind(Some(g(&sky)), g(&noisy)), FrameKind::Picture);
        assert_eq!(frame_kind(Some(g(&sky)), g(&sky)), FrameKind::Frozen);
        assert_eq!(frame_kind(Some(g(&dark)), g(&dark)), FrameKind::Black);
        let mut s = Stretches::default();
        for (f, k) in [
            (1, FrameKind::Picture),
            (2, FrameKind::Black),
            (3, FrameKind::Black),
            (4, FrameKind::Frozen),
            (5, FrameKind::Picture),
            (6, FrameKind::Black),
        ] {
            s.push(f, k);
        }
        assert_eq!(s.black, vec![[2, 3], [6, 6]]);
        assert_eq!(s.frozen, vec![[4, 4]]);
        assert_eq!(s.describe(), "black frames 2-3, 6; frozen frames 4");
        assert!(Stretches::default().is_empty());
    }
}
