(** * The monitor's linear row check in binary64 — qpsafe.monitor.row_holds.

    The Python function, in CPython floats (IEEE 754 binary64, round to nearest, no FMA):
<<
    s = 0.0
    for i in range(len(g)): s = s + g[i] * qdot[i]      # left to right
    lhs = s * dt
    rhs = gamma * (d - m)
    return lhs <= rhs - eps
>>
    Every operation is modelled as Flocq's [round] of the exact operation on the computed
    operands, in the binary64 format [FLT_exp (-1074) 53] (subnormals included, no overflow:
    every value below stays under 2^7 in magnitude), for any tie-breaking rule [choice]
    (CPython: ties to even).  The comparison [<=] of two finite floats is exact.

    Main theorem: [monitor_row_sound] (any eps in [2^-45, 1]) and its instance at the
    constants of constants.toml, [monitor_row_sound_constants]. *)

From Coq Require Import ZArith Reals Lra Psatz List.
From Flocq Require Import Core.
From Flocq.Prop Require Import Relative.
From QPSafe Require Import Constants.
Import ListNotations.
Open Scope R_scope.

(** u = 2^-53 (unit roundoff), h = 2^-60 (weakened bound of the subnormal error, 2^-1075). *)
Local Notation u := (/ 9007199254740992).
Local Notation h := (/ 1152921504606846976).

Ltac split_abs := repeat match goal with H : Rabs _ <= _ |- _ => apply Rabs_le_inv in H end.
Ltac close_abs := split_abs; try (apply Rabs_le; split); lra.

Lemma abs_mul_le a b A B : Rabs a <= A -> Rabs b <= B -> Rabs (a * b) <= A * B.
Proof.
  intros Ha Hb. rewrite Rabs_mult.
  apply Rmult_le_compat; auto using Rabs_pos.
Qed.

Section Binary64.

(** The tie-breaking rule of round-to-nearest (any: the proofs hold for every rule). *)
Variable choice : Z -> bool.

Definition fexp := FLT_exp (-1074) 53.
Definition rnd (x : R) : R := round radix2 fexp (Znearest choice) x.

Lemma half_eta_le : / 2 * bpow radix2 (-1074) <= h.
Proof.
  replace (/ 2 * bpow radix2 (-1074)) with (bpow radix2 (-1075)).
  2:{ change (/ 2) with (bpow radix2 (-1)). rewrite <- bpow_plus. reflexivity. }
  replace h with (bpow radix2 (-60)) by (simpl; reflexivity).
  apply bpow_le. lia.
Qed.

(** One rounding: |rnd x - x| <= u |x| + h  (Flocq's [error_N_FLT]). *)
Lemma rnd_err x : Rabs (rnd x - x) <= u * Rabs x + h.
Proof.
  destruct (error_N_FLT radix2 (-1074) 53 ltac:(lia) choice x) as (e & t & He & Ht & _ & Hr).
  unfold rnd, fexp. rewrite Hr.
  replace (x * (1 + e) + t - x) with (x * e + t) by ring.
  assert (Hu : Rabs e <= u) by (eapply Rle_trans; [exact He|]; simpl; lra).
  assert (Hh : Rabs t <= h) by (eapply Rle_trans; [exact Ht| apply half_eta_le]).
  eapply Rle_trans; [apply Rabs_triang|]. rewrite Rabs_mult.
  apply Rplus_le_compat; [|exact Hh].
  rewrite Rmult_comm. apply Rmult_le_compat_r; [apply Rabs_pos|exact Hu].
Qed.

Lemma rnd_close x B : Rabs x <= B -> Rabs (rnd x - x) <= u * B + h.
Proof.
  intros Hx. eapply Rle_trans; [apply rnd_err|]. lra.
Qed.

Lemma rnd_0 : rnd 0 = 0.
Proof. apply round_0. apply valid_rnd_N. Qed.

(** ** The computed row, in the code's order, and the exact row. *)

Fixpoint dot_fl (s : R) (l : list (R * R)) : R :=
  match l with [] => s | (a, b) :: t => dot_fl (rnd (s + rnd (a * b))) t end.

Fixpoint dot_ex (s : R) (l : list (R * R)) : R :=
  match l with [] => s | (a, b) :: t => dot_ex (s + a * b) t end.

Definition lhs_fl (g q : list R) (dt : R) : R := rnd (dot_fl 0 (combine g q) * dt).
Definition rhs_fl (d m gamma : R) : R := rnd (gamma * rnd (d - m)).

(** [row_holds(g, qdot, dt, d, m, gamma, eps)] returns True. *)
Definition row_accepts (g q : list R) (dt d m gamma eps : R) : Prop :=
  lhs_fl g q dt <= rnd (rhs_fl d m gamma - eps).

(** The exact real-number row (sum_i g_i qdot_i) dt <= gamma (d - m). *)
Definition row_exact (g q : list R) (dt d m gamma : R) : Prop :=
  dot_ex 0 (combine g q) * dt <= gamma * (d - m).

(** The input ranges of constants.toml (dt >= 0 is all the proof needs of dt_min). *)
Definition in_range (g q : list R) (dt d m gamma : R) : Prop :=
  length g = length q /\ (length g <= max_terms)%nat /\
  Forall (fun x => Rabs x <= g_abs_max) g /\ Forall (fun x => Rabs x <= qdot_abs_max) q /\
  dt_min <= dt <= dt_max /\ Rabs d <= d_abs_max /\ m_min <= m <= m_max /\
  gamma_min <= gamma <= gamma_max.

(** c = 2^-46, the error allowance of one term of the sum. *)
Local Notation c := (/ 70368744177664).

Lemma dot_err : forall l k sf se,
  (forall a b, In (a, b) l -> Rabs a <= 2 /\ Rabs b <= 4) ->
  (k + length l <= 7)%nat ->
  Rabs se <= 8 * INR k -> Rabs (sf - se) <= INR k * c ->
  Rabs (dot_ex se l) <= 8 * INR (k + length l) /\
  Rabs (dot_fl sf l - dot_ex se l) <= INR (k + length l) * c.
Proof.
  induction l as [|[a b] t IH]; intros k sf se Hin Hk Hse Hsf; simpl.
  - rewrite Nat.add_0_r. split; assumption.
  - replace (k + S (length t))%nat with (S k + length t)%nat by lia.
    destruct (Hin a b (or_introl eq_refl)) as [Ha Hb].
    assert (Hab : Rabs (a * b) <= 2 * 4) by (apply abs_mul_le; assumption).
    assert (Hk6 : INR k <= 6) by (replace 6 with (INR 6) by (simpl; lra); apply le_INR; simpl in Hk; lia).
    assert (Hk0 : 0 <= INR k) by apply pos_INR.
    pose proof (rnd_close (a * b) 8 ltac:(lra)) as Hp.
    assert (Hsum : Rabs (sf + rnd (a * b)) <= 65) by close_abs.
    pose proof (rnd_close _ _ Hsum) as Hs.
    apply IH.
    + intros a' b' Hi. apply Hin. right. exact Hi.
    + simpl in Hk. lia.
    + rewrite S_INR. close_abs.
    + rewrite S_INR. close_abs.
Qed.

Lemma combine_bounds (g q : list R) :
  Forall (fun x => Rabs x <= 2) g -> Forall (fun x => Rabs x <= 4) q ->
  forall a b, In (a, b) (combine g q) -> Rabs a <= 2 /\ Rabs b <= 4.
Proof.
  intros Hg Hq a b Hi. rewrite Forall_forall in Hg, Hq. split.
  - apply Hg. eapply in_combine_l. exact Hi.
  - apply Hq. eapply in_combine_r. exact Hi.
Qed.

(** ** Soundness of the row check, for any eps in [2^-45, 1]. *)
Theorem monitor_row_sound (g q : list R) (dt d m gamma eps : R) :
  (length g <= 7)%nat ->
  Forall (fun x => Rabs x <= 2) g -> Forall (fun x => Rabs x <= 4) q ->
  0 <= dt <= / 8 -> Rabs d <= 4 -> 0 <= m <= 1 -> 0 <= gamma <= 1 ->
  bpow radix2 (-45) <= eps <= 1 ->
  row_accepts g q dt d m gamma eps -> row_exact g q dt d m gamma.
Proof.
  intros Hn Hg Hq Hdt Hd Hm Hgam Heps Hacc.
  unfold row_accepts, lhs_fl, rhs_fl in Hacc. unfold row_exact.
  replace (bpow radix2 (-45)) with (/ 35184372088832) in Heps by (simpl; reflexivity).
  set (l := combine g q) in *.
  assert (Hl : (0 + length l <= 7)%nat) by (unfold l; rewrite combine_length; lia).
  destruct (dot_err l 0 0 0 (combine_bounds g q Hg Hq) Hl) as [HS Herr];
    [simpl; rewrite Rabs_R0; lra | simpl; rewrite Rminus_0_r, Rabs_R0; lra |].
  assert (HL7 : INR (0 + length l) <= 7)
    by (replace 7 with (INR 7) by (simpl; lra); apply le_INR; exact Hl).
  set (S := dot_ex 0 l) in *. set (s := dot_fl 0 l) in *.
  (* lhs: |fl(s dt) - S dt| *)
  assert (H1 : Rabs ((s - S) * dt) <= (7 * c) * / 8)
    by (apply abs_mul_le; [close_abs | close_abs]).
  assert (H2 : Rabs (s * dt) <= 57 * / 8) by (apply abs_mul_le; close_abs).
  pose proof (rnd_close _ _ H2) as H3.
  (* rhs: fl(gamma * fl(d - m)) *)
  assert (H4 : Rabs (d - m) <= 5) by close_abs.
  pose proof (rnd_close _ _ H4) as H5.
  assert (H6 : Rabs (gamma * (rnd (d - m) - (d - m))) <= 1 * (u * 5 + h))
    by (apply abs_mul_le; close_abs).
  assert (H7 : Rabs (gamma * rnd (d - m)) <= 1 * 6) by (apply abs_mul_le; close_abs).
  pose proof (rnd_close _ _ H7) as H8.
  assert (H9 : Rabs (rnd (gamma * rnd (d - m)) - eps) <= 8) by close_abs.
  pose proof (rnd_close _ _ H9) as H10.
  assert (Hexp : (s - S) * dt = s * dt - S * dt) by ring.
  assert (Hexp' : gamma * (rnd (d - m) - (d - m)) = gamma * rnd (d - m) - gamma * (d - m)) by ring.
  rewrite Hexp in H1. rewrite Hexp' in H6.
  split_abs. lra.
Qed.

(** The same at the constants of constants.toml (eps = 2^-40) over its input ranges. *)
Theorem monitor_row_sound_constants (g q : list R) (dt d m gamma : R) :
  in_range g q dt d m gamma ->
  row_accepts g q dt d m gamma eps -> row_exact g q dt d m gamma.
Proof.
  intros (Hlen & Hn & Hg & Hq & Hdt & Hd & Hm & Hgam) Hacc.
  unfold max_terms, g_abs_max, qdot_abs_max, d_abs_max, m_min, m_max, gamma_min, gamma_max,
    dt_min, dt_max, dt_min_log2, dt_max_log2 in *.
  apply (monitor_row_sound g q dt d m gamma eps Hn Hg Hq); try assumption; try lra.
  - replace (bpow radix2 (-3)) with (/ 8) in Hdt by (simpl; lra).
    pose proof (bpow_gt_0 radix2 (-12)). lra.
  - unfold eps, eps_log2. split.
    + apply bpow_le. lia.
    + replace 1 with (bpow radix2 0) by reflexivity. apply bpow_le. lia.
Qed.

(** The recovery monitor's rows for a violated element (qpsafe.qpmode): row_holds with d = m, i.e.
    g.qdot.dt <= -eps in floats.  Accepted, the command does not move toward the element to
    first order: (sum g_i qdot_i) dt <= 0. *)
Corollary recovery_row_sound (g q : list R) (dt m gamma : R) :
  in_range g q dt m m gamma ->
  row_accepts g q dt m m gamma eps -> dot_ex 0 (combine g q) * dt <= 0.
Proof.
  intros Hr Hacc. pose proof (monitor_row_sound_constants g q dt m m gamma Hr Hacc) as H.
  unfold row_exact in H. lra.
Qed.

(** The monitor's callers clamp d into [-d_abs_max, d_abs_max] and raise dt to dt_min
    (qpsafe.monitor.clamp_distance, row_dt).  Lowering d is sound: *)
Lemma row_exact_d_mono (g q : list R) (dt d d' m gamma : R) :
  0 <= gamma -> d' <= d -> row_exact g q dt d' m gamma -> row_exact g q dt d m gamma.
Proof. unfold row_exact. intros Hg Hd H. nra. Qed.

(** Raising dt to dt' is sound when the row's sum is >= 0 or its right side is >= 0 (and only
    then: a command moving away, S < 0, with gamma (d - m) < 0 may pass at dt' and fail at dt). *)
Lemma row_exact_dt_mono (g q : list R) (dt dt' d m gamma : R) :
  0 <= dt <= dt' ->
  0 <= dot_ex 0 (combine g q) \/ 0 <= gamma * (d - m) ->
  row_exact g q dt' d m gamma -> row_exact g q dt d m gamma.
Proof.
  unfold row_exact. intros Hdt [HS|Hr] H.
  - assert (dot_ex 0 (combine g q) * dt <= dot_ex 0 (combine g q) * dt') by
      (apply Rmult_le_compat_l; lra). lra.
  - destruct (Rle_lt_dec 0 (dot_ex 0 (combine g q))) as [HS|HS].
    + assert (dot_ex 0 (combine g q) * dt <= dot_ex 0 (combine g q) * dt') by
        (apply Rmult_le_compat_l; lra). lra.
    + nra.
Qed.

End Binary64.
