//! Cross-validation over videos: a fixed, class-stratified fold of every video,
//! each fold's figures, their mean, spread and worst fold, bootstrap intervals
//! over videos, and the choice of a value on training folds only.
//!
//! Every figure here is pooled from counts that add over videos (IDF1 from
//! identity-matched boxes, MOTA from misses, false positives and switches,
//! tracks found, false tracks): identities never cross videos, so pooling the
//! counts gives the same figure as pooling the rows.

use serde::Serialize;

use super::Figures;

/// What one video's score adds to a pool.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Counts {
    pub videos: u64,
    pub num_gt: u64,
    pub num_hyp: u64,
    pub idtp: u64,
    pub fn_: u64,
    pub fp: u64,
    pub idsw: u64,
    pub gt_tracks: u64,
    pub detected_tracks: u64,
    pub false_tracks: u64,
}

/// The figures a pool is judged by.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Headline {
    pub idf1: f64,
    pub mota: f64,
    /// Ground-truth tracks detected, %.
    pub detected_pct: f64,
    pub false_tracks_per_video: f64,
}

impl Headline {
    /// The figures in [`Headline::NAMES`] order.
    pub fn values(&self) -> [f64; 4] {
        [
            self.idf1,
            self.mota,
            self.detected_pct,
            self.false_tracks_per_video,
        ]
    }

    pub const NAMES: [&'static str; 4] = ["IDF1", "MOTA", "detected %", "false/video"];
}

impl Counts {
    /// The counts of one video's figures.
    pub fn of(f: &Figures) -> Self {
        Self {
            videos: 1,
            num_gt: f.mot.num_gt,
            num_hyp: f.mot.num_hyp,
            idtp: f.mot.idtp,
            fn_: f.mot.fn_,
            fp: f.mot.fp,
            idsw: f.mot.idsw,
            gt_tracks: f.tracks.gt_tracks,
            detected_tracks: f.tracks.detected_tracks,
            false_tracks: f.tracks.false_tracks,
        }
    }

    pub fn add(&mut self, o: &Counts) {
        self.videos += o.videos;
        self.num_gt += o.num_gt;
        self.num_hyp += o.num_hyp;
        self.idtp += o.idtp;
        self.fn_ += o.fn_;
        self.fp += o.fp;
        self.idsw += o.idsw;
        self.gt_tracks += o.gt_tracks;
        self.detected_tracks += o.detected_tracks;
        self.false_tracks += o.false_tracks;
    }

    /// The sum of `items`.
    pub fn sum<'a>(items: impl IntoIterator<Item = &'a Counts>) -> Counts {
        let mut c = Counts::default();
        for i in items {
            c.add(i);
        }
        c
    }

    pub fn headline(&self) -> Headline {
        let ratio = |a: f64, b: u64| if b == 0 { 0.0 } else { a / b as f64 };
        Headline {
            idf1: ratio(2.0 * self.idtp as f64, self.num_gt + self.num_hyp),
            mota: if self.num_gt == 0 {
                0.0
            } else {
                1.0 - (self.fn_ + self.fp + self.idsw) as f64 / self.num_gt as f64
            },
            detected_pct: 100.0 * ratio(self.detected_tracks as f64, self.gt_tracks),
            false_tracks_per_video: ratio(self.false_tracks as f64, self.videos),
        }
    }
}

/// The fold of each video: videos sorted by class, then name, are dealt to the
/// folds in turn, so each class is spread evenly and fold sizes differ by at
/// most one. The deal depends only on the names, so the same videos fall into
/// the same folds at every commit.
pub fn assign_folds(stems: &[String], classes: &[String], k: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..stems.len()).collect();
    order.sort_by(|&a, &b| (&classes[a], &stems[a]).cmp(&(&classes[b], &stems[b])));
    let mut fold = vec![0; stems.len()];
    for (n, &i) in order.iter().enumerate() {
        fold[i] = n % k.max(1);
    }
    fold
}

/// Mean and sample standard deviation (0 for fewer than two values).
pub fn mean_sd(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    if values.is_empty() {
        return (0.0, 0.0);
    }
    let mean = values.iter().sum::<f64>() / n;
    if values.len() < 2 {
        return (mean, 0.0);
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt())
}

/// A 95 % percentile interval of each headline figure over `reps` resamples of
/// `videos` with replacement (fixed seed: the same interval at every run).
pub fn bootstrap(videos: &[Counts], reps: usize, seed: u64) -> [(f64, f64); 4] {
    if videos.is_empty() {
        return [(0.0, 0.0); 4];
    }
    let mut rng = skywatch_sim::rng::Rng::new(seed);
    let n = videos.len() as u64;
    let mut samples: [Vec<f64>; 4] = Default::default();
    for _ in 0..reps {
        let mut c = Counts::default();
        for _ in 0..videos.len() {
            c.add(&videos[(rng.next_u64() % n) as usize]);
        }
        for (s, v) in samples.iter_mut().zip(c.headline().values()) {
            s.push(v);
        }
    }
    samples.map(|mut s| {
        s.sort_by(f64::total_cmp);
        let at = |q: f64| s[((q * (s.len() - 1) as f64).round() as usize).min(s.len() - 1)];
        (at(0.025), at(0.975))
    })
}

/// The counts of each fold, from each video's counts and fold.
pub fn per_fold(videos: &[Counts], folds: &[usize], k: usize) -> Vec<Counts> {
    let mut out = vec![Counts::default(); k];
    for (c, &f) in videos.iter().zip(folds) {
        out[f].add(c);
    }
    out
}

/// The pooled IDF1 of each fold.
fn idf1_per_fold(videos: &[Counts], folds: &[usize], k: usize) -> Vec<f64> {
    per_fold(videos, folds, k)
        .iter()
        .map(|c| c.headline().idf1)
        .collect()
}

/// Which candidate a held-out fold is scored with, chosen on the other folds.
#[derive(Debug, Clone, Serialize)]
pub struct FoldChoice {
    pub fold: usize,
    /// Index into the candidates; 0 (the first listed, the simplest) unless
    /// another beat it on the training folds by more than one standard
    /// deviation of the per-fold difference.
    pub chosen: usize,
    /// Mean IDF1 gain of the chosen candidate over candidate 0 on the
    /// training folds, and its standard deviation over those folds.
    pub gain: f64,
    pub gain_sd: f64,
    /// The held-out fold's figures with the chosen candidate.
    pub held_out: Headline,
}

/// For each fold, the candidate chosen on the other folds and its figures on
/// the held-out one. `by_candidate[c][v]` is video `v`'s counts under
/// candidate `c`. A candidate is taken over candidate 0 only when its mean
/// per-fold IDF1 gain on the training folds exceeds one standard deviation of
/// that gain; of several, the one with the largest mean gain.
pub fn choose(by_candidate: &[Vec<Counts>], folds: &[usize], k: usize) -> Vec<FoldChoice> {
    let fold_idf1: Vec<Vec<f64>> = by_candidate
        .iter()
        .map(|videos| idf1_per_fold(videos, folds, k))
        .collect();
    (0..k)
        .map(|held| {
            let mut best = (0, 0.0, 0.0);
            for (c, scores) in fold_idf1.iter().enumerate().skip(1) {
                let gains: Vec<f64> = (0..k)
                    .filter(|&j| j != held)
                    .map(|j| scores[j] - fold_idf1[0][j])
                    .collect();
                let (gain, sd) = mean_sd(&gains);
                if gain > sd && gain > best.1 {
                    best = (c, gain, sd);
                }
            }
            let counts = per_fold(&by_candidate[best.0], folds, k)[held];
            FoldChoice {
                fold: held,
                chosen: best.0,
                gain: best.1,
                gain_sd: best.2,
                held_out: counts.headline(),
            }
        })
        .collect()
}

/// Resamples of the bootstrap intervals.
const BOOTSTRAP_REPS: usize = 2000;
/// Seed of the bootstrap: the same intervals at every run.
const BOOTSTRAP_SEED: u64 = 0x5EED_0035;

/// One figure over the folds: mean, spread and worst held-out fold, the
/// figure pooled over every video, and its 95 % bootstrap interval over videos.
#[derive(Debug, Clone, Serialize)]
pub struct Spread {
    pub figure: &'static str,
    pub mean: f64,
    pub sd: f64,
    pub worst: f64,
    pub worst_fold: usize,
    pub pooled: f64,
    pub interval: (f64, f64),
}

/// The cross-validated figures of one group of videos (a class, or `all`).
#[derive(Debug, Clone, Serialize)]
pub struct GroupCv {
    pub group: String,
    pub videos: u64,
    /// Each held-out fold's figures.
    pub folds: Vec<Headline>,
    pub figures: Vec<Spread>,
}

impl GroupCv {
    /// From each video's counts (those outside the group are `None`).
    fn new(group: &str, videos: &[Option<Counts>], folds: &[usize], k: usize) -> Self {
        let mut per = vec![Counts::default(); k];
        let mut members = Vec::new();
        for (c, &f) in videos.iter().zip(folds) {
            if let Some(c) = c {
                per[f].add(c);
                members.push(*c);
            }
        }
        let fold_figures: Vec<Headline> = per.iter().map(Counts::headline).collect();
        let pooled = Counts::sum(&members).headline().values();
        let intervals = bootstrap(&members, BOOTSTRAP_REPS, BOOTSTRAP_SEED);
        let figures = (0..4)
            .map(|i| {
                let values: Vec<f64> = fold_figures.iter().map(|h| h.values()[i]).collect();
                let (mean, sd) = mean_sd(&values);
                // Fewer false tracks is better; more of every other figure.
                let lower_is_better = i == 3;
                let worst_fold = (0..values.len())
                    .reduce(|a, b| {
                        let worse = if lower_is_better {
                            values[b] > values[a]
                        } else {
                            values[b] < values[a]
                        };
                        if worse {
                            b
                        } else {
                            a
                        }
                    })
                    .unwrap_or(0);
                Spread {
                    figure: Headline::NAMES[i],
                    mean,
                    sd,
                    worst: values.get(worst_fold).copied().unwrap_or(0.0),
                    worst_fold,
                    pooled: pooled[i],
                    interval: intervals[i],
                }
            })
            .collect();
        Self {
            group: group.to_string(),
            videos: members.len() as u64,
            folds: fold_figures,
            figures,
        }
    }

    fn print(&self) {
        let cells: Vec<String> = self
            .figures
            .iter()
            .map(|s| {
                format!(
                    "{:>7.3} ±{:<6.3} {:>7.3}  [{:.3}, {:.3}]",
                    s.mean, s.sd, s.worst, s.interval.0, s.interval.1
                )
            })
            .collect();
        println!(
            "{:<18} {}",
            format!("{} ({})", self.group, self.videos),
            cells.join(" | ")
        );
    }
}

/// One candidate of `--try`: its held-out IDF1 on each fold.
#[derive(Debug, Clone, Serialize)]
pub struct CandidateCv {
    pub label: String,
    pub idf1_per_fold: Vec<f64>,
    pub mean: f64,
    pub sd: f64,
}

/// What `eval halmstad --folds K [--try …]` reports.
#[derive(Debug, Clone, Serialize)]
pub struct CvReport {
    pub folds: usize,
    /// The fold of each video.
    pub assignment: Vec<(String, usize)>,
    /// The configuration as given (the first candidate), per class and `all`.
    pub given: Vec<GroupCv>,
    /// With `--try`: every candidate's held-out IDF1 per fold…
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub candidates: Vec<CandidateCv>,
    /// …the candidate each fold was scored with, chosen on the other folds…
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub choices: Vec<FoldChoice>,
    /// …and the held-out figures of those choices, per class and `all`: the
    /// cross-validated result of choosing between the candidates.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub chosen: Vec<GroupCv>,
}

impl CvReport {
    /// `by_candidate[c][v]`: video `v`'s counts under candidate `c` (candidate
    /// 0 is the configuration as given).
    pub fn new(
        labels: Vec<String>,
        stems: Vec<String>,
        classes: Vec<String>,
        by_candidate: &[Vec<Counts>],
        k: usize,
    ) -> Self {
        let folds = assign_folds(&stems, &classes, k);
        let mut report = Self {
            folds: k,
            assignment: stems.into_iter().zip(folds.iter().copied()).collect(),
            given: Vec::new(),
            candidates: Vec::new(),
            choices: Vec::new(),
            chosen: Vec::new(),
        };
        let grouped = |videos: &[Counts]| report.groups(&classes, videos);
        let given = grouped(&by_candidate[0]);
        let (mut candidates, mut choices, mut chosen) = (Vec::new(), Vec::new(), Vec::new());
        if by_candidate.len() > 1 {
            candidates = labels
                .into_iter()
                .zip(by_candidate)
                .map(|(label, videos)| {
                    let idf1 = idf1_per_fold(videos, &folds, k);
                    let (mean, sd) = mean_sd(&idf1);
                    CandidateCv {
                        label,
                        idf1_per_fold: idf1,
                        mean,
                        sd,
                    }
                })
                .collect();
            choices = choose(by_candidate, &folds, k);
            // Each video as scored by its fold's choice.
            let held_out: Vec<Counts> = folds
                .iter()
                .enumerate()
                .map(|(v, &f)| by_candidate[choices[f].chosen][v])
                .collect();
            chosen = grouped(&held_out);
        }
        report.given = given;
        report.candidates = candidates;
        report.choices = choices;
        report.chosen = chosen;
        report
    }

    pub fn print(&self) {
        let sizes: Vec<String> = (0..self.folds)
            .map(|f| {
                self.assignment
                    .iter()
                    .filter(|(_, x)| *x == f)
                    .count()
                    .to_string()
            })
            .collect();
        println!(
            "\ncross-validation: {} folds by video, stratified by class ({} videos each)",
            self.folds,
            sizes.join(", ")
        );
        let header = || {
            let cols: Vec<String> = Headline::NAMES
                .iter()
                .map(|n| format!("{:<37}", format!("{n}: mean ±sd  worst  [95 % interval]")))
                .collect();
            println!("{:<18} {}", "", cols.join(" | "));
        };
        let fold_rows = |groups: &[GroupCv]| {
            if let Some(all) = groups.iter().find(|g| g.group == "all") {
                for (f, h) in all.folds.iter().enumerate() {
                    println!(
                        "  fold {f}: IDF1 {:.3}  MOTA {:.3}  detected {:.1} %  false tracks/video {:.2}",
                        h.idf1, h.mota, h.detected_pct, h.false_tracks_per_video
                    );
                }
            }
        };
        println!("the configuration as given (held-out folds):");
        header();
        self.given.iter().for_each(GroupCv::print);
        fold_rows(&self.given);
        if self.candidates.is_empty() {
            return;
        }
        println!("\ncandidates (held-out IDF1 per fold):");
        for (i, c) in self.candidates.iter().enumerate() {
            let folds: Vec<String> = c.idf1_per_fold.iter().map(|v| format!("{v:.3}")).collect();
            let label = if c.label.is_empty() {
                "as given"
            } else {
                &c.label
            };
            println!(
                "  {i}: {label:<40} {:.3} ±{:.3}   [{}]",
                c.mean,
                c.sd,
                folds.join(" ")
            );
        }
        for ch in &self.choices {
            println!(
                "  fold {} scored with candidate {} (training-fold gain {:+.3} ±{:.3})",
                ch.fold, ch.chosen, ch.gain, ch.gain_sd
            );
        }
        println!("\nchosen on the training folds, scored on the held-out fold:");
        header();
        self.chosen.iter().for_each(GroupCv::print);
        fold_rows(&self.chosen);
    }
}

/// Whether the value candidate `c` (≥ 1) reverts earns its place against
/// candidate 0 (the configuration as given) on the folds other than `held`:
/// the given configuration's IDF1 gain over candidate `c`, per fold, has a mean
/// above one standard deviation. Returns (keeps, mean gain, sd).
pub fn earns_place(
    by_candidate: &[Vec<Counts>],
    c: usize,
    folds: &[usize],
    k: usize,
    held: Option<usize>,
) -> (bool, f64, f64) {
    let (given, reverted) = (
        idf1_per_fold(&by_candidate[0], folds, k),
        idf1_per_fold(&by_candidate[c], folds, k),
    );
    let gains: Vec<f64> = (0..k)
        .filter(|&j| Some(j) != held)
        .map(|j| given[j] - reverted[j])
        .collect();
    let (mean, sd) = mean_sd(&gains);
    (mean > sd, mean, sd)
}

/// One value of an ablation: what reverting it to its default costs.
#[derive(Debug, Clone, Serialize)]
pub struct KeyCv {
    pub key: String,
    pub value: String,
    pub default: String,
    /// IDF1 of the configuration as given minus IDF1 with this value at its
    /// default, mean and standard deviation over all folds.
    pub gain: f64,
    pub gain_sd: f64,
    /// Folds whose training folds keep the value.
    pub kept_in_folds: usize,
}

/// What `eval halmstad --folds K --ablate` reports.
#[derive(Debug, Clone, Serialize)]
pub struct AblationReport {
    pub keys: Vec<KeyCv>,
    /// Per held-out fold: the keys its training folds keep.
    pub kept_per_fold: Vec<Vec<String>>,
    /// The held-out figures of each fold's pruned configuration, per class and
    /// `all`: the cross-validated result of pruning.
    pub pruned: Vec<GroupCv>,
}

impl AblationReport {
    pub fn print(&self, folds: usize) {
        println!("\nablation: each value set back to its default (IDF1 gain of the value, over {folds} folds)");
        for k in &self.keys {
            println!(
                "  {:<44} {:>8} (default {:>8})  gain {:+.4} ±{:.4}  {}",
                k.key,
                k.value,
                k.default,
                k.gain,
                k.gain_sd,
                match k.kept_in_folds {
                    0 => "dropped in every fold".to_string(),
                    n if n == folds => "kept in every fold".to_string(),
                    n => format!("kept in {n} of {folds} folds"),
                }
            );
        }
        let kept: Vec<String> = self
            .kept_per_fold
            .iter()
            .map(|k| k.len().to_string())
            .collect();
        println!(
            "values kept per fold: {} of {} (chosen on the training folds)",
            kept.join(", "),
            self.keys.len()
        );
        println!("\npruned on the training folds, scored on the held-out fold:");
        self.pruned.iter().for_each(GroupCv::print);
    }
}

impl CvReport {
    /// The figures of `videos` (each video scored by its fold's configuration)
    /// per class of `classes` and `all`.
    pub fn groups(&self, classes: &[String], videos: &[Counts]) -> Vec<GroupCv> {
        let folds: Vec<usize> = self.assignment.iter().map(|(_, f)| *f).collect();
        let mut groups: Vec<String> = classes.to_vec();
        groups.sort();
        groups.dedup();
        groups.push("all".to_string());
        groups
            .iter()
            .map(|g| {
                let members: Vec<Option<Counts>> = videos
                    .iter()
                    .zip(classes)
                    .map(|(c, class)| (g == "all" || g == class).then_some(*c))
                    .collect();
                GroupCv::new(g, &members, &folds, self.folds)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn video(idtp: u64, gt: u64, hyp: u64) -> Counts {
        Counts {
            videos: 1,
            num_gt: gt,
            num_hyp: hyp,
            idtp,
            fn_: gt - idtp,
            fp: hyp - idtp,
            gt_tracks: 1,
            detected_tracks: u64::from(idtp > 0),
            ..Counts::default()
        }
    }

    #[test]
    fn folds_spread_every_class_evenly_and_depend_only_on_the_names() {
        let stems: Vec<String> = (0..23).map(|i| format!("V_{i:03}")).collect();
        let classes: Vec<String> = (0..23)
            .map(|i| ["bird", "drone", "airplane"][i % 3].to_string())
            .collect();
        let folds = assign_folds(&stems, &classes, 5);
        for f in 0..5 {
            let n = folds.iter().filter(|&&x| x == f).count();
            assert!((4..=5).contains(&n), "fold {f} has {n} videos");
        }
        for class in ["bird", "drone", "airplane"] {
            let mut per = [0; 5];
            for (i, &f) in folds.iter().enumerate() {
                if classes[i] == class {
                    per[f] += 1;
                }
            }
            let (lo, hi) = (per.iter().min().unwrap(), per.iter().max().unwrap());
            assert!(hi - lo <= 1, "{class}: {per:?}");
        }
        // The same names in another order land in the same folds.
        let mut rev_stems = stems.clone();
        let mut rev_classes = classes.clone();
        rev_stems.reverse();
        rev_classes.reverse();
        let rev = assign_folds(&rev_stems, &rev_classes, 5);
        for (i, s) in stems.iter().enumerate() {
            let j = rev_stems.iter().position(|x| x == s).unwrap();
            assert_eq!(folds[i], rev[j], "{s}");
        }
    }

    #[test]
    fn pooled_counts_give_the_figures_of_their_definitions() {
        let c = Counts::sum(&[video(50, 100, 80), video(30, 40, 40)]);
        let h = c.headline();
        assert!((h.idf1 - 2.0 * 80.0 / 260.0).abs() < 1e-12);
        // FN = 50 + 10, FP = 30 + 10, no switches.
        assert!((h.mota - (1.0 - 100.0 / 140.0)).abs() < 1e-12);
        assert_eq!(h.detected_pct, 100.0);
        assert_eq!(Counts::default().headline(), Headline::default());
    }

    #[test]
    fn the_bootstrap_interval_holds_the_pooled_figure_and_narrows_with_more_videos() {
        let few: Vec<Counts> = (0..10).map(|i| video(10 + 8 * (i % 5), 60, 60)).collect();
        let many: Vec<Counts> = (0..200).map(|i| few[i % 10]).collect();
        let pooled = Counts::sum(&few).headline().idf1;
        let [(lo, hi), ..] = bootstrap(&few, 1000, 7);
        assert!(lo < pooled && pooled < hi, "{lo} {pooled} {hi}");
        let [(lo2, hi2), ..] = bootstrap(&many, 1000, 7);
        assert!(hi2 - lo2 < (hi - lo) / 2.0, "{lo2}..{hi2} vs {lo}..{hi}");
        // Fixed seed: the same interval again.
        assert_eq!(bootstrap(&few, 1000, 7), bootstrap(&few, 1000, 7));
    }

    #[test]
    fn a_candidate_is_chosen_only_when_it_beats_the_first_by_more_than_the_spread_of_the_folds() {
        let folds: Vec<usize> = (0..20).map(|i| i % 5).collect();
        let base: Vec<Counts> = (0..20)
            .map(|i| video(40 + (i % 3) as u64, 100, 100))
            .collect();
        // Better on every fold by about 0.1 IDF1.
        let better: Vec<Counts> = base.iter().map(|c| video(c.idtp + 10, 100, 100)).collect();
        // Better on average, but by far less than its spread over the folds.
        let noisy: Vec<Counts> = base
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let d = if i % 5 == 0 { 30 } else { 0 };
                video(
                    (c.idtp + d).saturating_sub(if i % 5 == 1 { 20 } else { 0 }),
                    100,
                    100,
                )
            })
            .collect();
        let picks = choose(&[base.clone(), better.clone()], &folds, 5);
        assert!(picks.iter().all(|p| p.chosen == 1), "{picks:?}");
        let expect = per_fold(&better, &folds, 5);
        for p in &picks {
            assert_eq!(p.held_out, expect[p.fold].headline());
        }
        let picks = choose(&[base.clone(), noisy], &folds, 5);
        assert!(picks.iter().all(|p| p.chosen == 0), "{picks:?}");
        // The held-out fold never takes part in its own choice: a candidate
        // that is only better on fold 0 is not chosen for fold 0.
        let only0: Vec<Counts> = base
            .iter()
            .enumerate()
            .map(|(i, c)| {
                if i % 5 == 0 {
                    video(c.idtp + 30, 100, 100)
                } else {
                    *c
                }
            })
            .collect();
        let picks = choose(&[base, only0], &folds, 5);
        assert_eq!(picks[0].chosen, 0);
    }

    #[test]
    fn a_value_earns_its_place_only_on_folds_other_than_the_held_out_one() {
        let folds: Vec<usize> = (0..10).map(|i| i % 5).collect();
        let given: Vec<Counts> = (0..10).map(|_| video(60, 100, 100)).collect();
        // Set back, the value costs IDF1 on every fold but fold 2.
        let reverted: Vec<Counts> = (0..10)
            .map(|i| video(if i % 5 == 2 { 60 } else { 50 }, 100, 100))
            .collect();
        let by = [given, reverted];
        let (keep, gain, sd) = earns_place(&by, 1, &folds, 5, Some(2));
        assert!(
            keep && (gain - 0.1).abs() < 1e-9 && sd < 1e-9,
            "{gain} {sd}"
        );
        // Over all folds the gain is spread by fold 2's zero, yet still kept.
        let (keep, gain, sd) = earns_place(&by, 1, &folds, 5, None);
        assert!(keep && gain < 0.1 && sd > 0.0, "{gain} {sd}");
        // A value whose gain is as often negative as positive is dropped.
        let mixed: Vec<Counts> = (0..10)
            .map(|i| video(if i % 2 == 0 { 70 } else { 50 }, 100, 100))
            .collect();
        let by = [by[0].clone(), mixed];
        assert!(!earns_place(&by, 1, &folds, 5, None).0);
    }
}
